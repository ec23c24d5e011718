"""What every entry point shares: errors a user can fix, one handler for them, quiet logs.

The mains (experiments.*, data_gen.make_dataset, data_gen.height_dataset)
run through :func:`run`:

    if __name__ == "__main__":
      errors.run(main, "experiments.train")

which is absl's ``app.run(main)`` with, around ``main``:
  * a user error (:func:`is_user_error`: a bad config field, dataset,
    checkpoint, mesh or file, an OSError, out of memory) printed as one line
    ``<prog>: error: <file or field>: <reason>``, exit status 1;
  * Ctrl-C: ``<prog>: interrupted``, exit 130; SIGTERM: ``<prog>: terminated``,
    exit 143 (raised as KeyboardInterrupt, so every ``with`` block, e.g.
    gdc_jax.files.atomic.atomic_output, removes its temporaries on the way out);
  * ``--debug`` (or the environment variable GDC_DEBUG=1) also prints the
    traceback; any other exception is a bug and keeps its traceback;
  * third-party INFO logs (orbax, absl, ...) at WARNING unless ``--verbosity``
    or ``--logger_levels`` asks for them (:func:`quiet_third_party_logs`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import traceback
from typing import Callable, Iterator, Mapping

EXIT_ERROR, EXIT_INTERRUPTED, EXIT_TERMINATED = 1, 130, 143
DEBUG_ENV = "GDC_DEBUG"
# Installed packages whose INFO logs are noise in a run. Some log through
# absl.logging (logger 'absl'), so their records are matched by file path too.
THIRD_PARTY = ("orbax", "jax", "jaxlib", "flax", "tensorboardX", "grain", "etils", "mitsuba", "drjit")


class UserError(Exception):
  """The base of every error that is the user's to fix: str() is '<file or field>: <reason>'.

  Subclassed by each layer's own kinds (files.atomic.FormatError,
  files.datasets.DatasetError, restoration.model_folder.CheckpointError,
  training.train_log.NonFiniteError, ConfigError, the CLI's and the page's), so
  one rule, :func:`is_user_error`, tells a front end what to print as one line.
  """


class ConfigError(UserError, ValueError):
  """A config field or flag with an impossible value; str() names the field and the value."""


class Terminated(KeyboardInterrupt):
  """SIGTERM, raised like Ctrl-C so `with` blocks clean up on the way out."""


def is_user_error(error: BaseException) -> bool:
  """Whether `error` is the user's (or the machine's) to fix: one line, no traceback.

  A UserError, an OSError (a missing file, a full disk, a permission) or
  MemoryError; anything else is a bug and keeps its traceback.
  """
  return isinstance(error, (UserError, OSError, MemoryError))


def one_line(error: BaseException, prog: str) -> str:
  """'<file>: <reason>' of a known error, on one line."""
  if isinstance(error, MemoryError):
    return f"{prog}: out of memory; try a smaller config (batch, patch, resolution, workers)"
  if isinstance(error, OSError) and error.strerror:
    return f"{error.filename if error.filename is not None else prog}: {error.strerror}"
  return " ".join(str(error).split()) or f"{prog}: {type(error).__name__}"


def debug_requested(flag: bool = False) -> bool:
  """--debug, or GDC_DEBUG set to anything but '' or '0'."""
  return bool(flag) or os.environ.get(DEBUG_ENV, "") not in ("", "0")


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
  """Inside, SIGTERM raises Terminated in the main thread (elsewhere: unchanged)."""
  if threading.current_thread() is not threading.main_thread():
    yield
    return

  def raise_terminated(signum, frame):
    del signum, frame
    raise Terminated()

  previous = signal.signal(signal.SIGTERM, raise_terminated)
  try:
    yield
  finally:
    signal.signal(signal.SIGTERM, previous)


def handle(fn: Callable[[], int | None], prog: str, debug: bool = False) -> int:
  """Runs fn() under the policy of the module docstring; returns the exit status."""
  try:
    with sigterm_raises():
      return fn() or 0
  except KeyboardInterrupt as e:
    if debug:
      traceback.print_exc()
    terminated = isinstance(e, Terminated)
    print(f"{prog}: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
    return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
  except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
    if not is_user_error(e):
      raise
    if debug:
      traceback.print_exc()
    print(f"{prog}: error: {one_line(e, prog)}", file=sys.stderr)
    return EXIT_ERROR


class _PackageLevels(logging.Filter):
  """Drops a record of a THIRD_PARTY package below the level of the logger named after it."""

  def filter(self, record: logging.LogRecord) -> bool:
    path = record.pathname.replace(os.sep, "/")
    for package in THIRD_PARTY:
      if f"-packages/{package}/" in path:
        return record.levelno >= logging.getLogger(package).getEffectiveLevel()
    return True


_FILTER = _PackageLevels()


def quiet_third_party_logs(verbose: bool = False, levels: Mapping[str, str] = ()) -> None:
  """THIRD_PARTY loggers at WARNING, unless `verbose` or named in `levels` (--logger_levels).

  Records that a package sends through absl.logging (orbax does) arrive on
  the 'absl' logger; a filter there applies the package's own logger level,
  so ``--logger_levels=orbax:INFO`` (or WARNING) works as it reads.
  """
  for package in THIRD_PARTY:
    if package not in levels:
      logging.getLogger(package).setLevel(logging.NOTSET if verbose else logging.WARNING)
  absl_logger = logging.getLogger("absl")
  if _FILTER not in absl_logger.filters:
    absl_logger.addFilter(_FILTER)


def run(main: Callable[[list[str]], int | None], prog: str) -> None:
  """absl's app.run(main) with the error handler, --debug and quiet logs (module docstring)."""
  from absl import app  # pylint: disable=g-import-not-at-top
  from absl import flags  # pylint: disable=g-import-not-at-top

  if "debug" not in flags.FLAGS:
    flags.DEFINE_bool("debug", False, f"print the traceback of an error (also: {DEBUG_ENV}=1)")

  def guarded(argv):
    fl = flags.FLAGS
    quiet_third_party_logs(verbose=fl["verbosity"].present, levels=fl.logger_levels or {})
    return handle(lambda: main(argv), prog, debug=debug_requested(fl.debug))

  app.run(guarded)
