"""What every entry point shares: errors a user can fix, one handler for them, quiet logs.

The mains (experiments.*, data_gen.make_dataset, data_gen.height_dataset)
run through :func:`run`:

    if __name__ == "__main__":
      errors.run(main, "experiments.train")

which is absl's ``app.run(main)`` with, before ``main``: a bad flag or
``--config.<field>`` override printed as the same one line (:func:`parse_flags`); around ``main``:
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
import re
import signal
import sys
import threading
import traceback
from typing import Callable, Iterator, Mapping, Sequence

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


# An override of a config field (``--config.batch=8``): the config flag's name, the field path.
_OVERRIDE = re.compile(r"--?(?:no)?(\w+)\.([\w.]+)(?:=.*)?", re.DOTALL)
_DEBUG_FLAG = re.compile(r"--?debug(?:=(?:true|t|1|yes|y))?", re.IGNORECASE)


def _from_config_override(error: BaseException) -> bool:
  """Whether `error` was raised while ml_collections applied a --config.<field> override."""
  tb = error.__traceback__
  while tb is not None:
    if tb.tb_frame.f_code.co_filename.replace(os.sep, "/").endswith(
        "ml_collections/config_flags/config_path.py"):
      return True
    tb = tb.tb_next
  return False


def _missing_field_line(error: BaseException, argv: Sequence[str]) -> str:
  """'--config.nosuch: the config has no field 'nosuch'' for ml_collections' Attribute/KeyError."""
  message = error
  while isinstance(message, BaseException):  # AttributeError(KeyError("'nosuch'\nDid you mean"))
    message = message.args[0] if message.args else ""
  message = str(message)
  lookup = re.search(r"Attempting to lookup: (\S+)", message)  # a field of a non-ConfigDict
  key = re.match(r"'([^'\n]*)'", message)
  missing = lookup.group(1) if lookup else key.group(1) if key else None
  overrides = [m.groups() for m in map(_OVERRIDE.fullmatch, argv[1:]) if m]
  named = [(flag, path) for flag, path in overrides
           if missing is not None and (path == missing or missing in path.split("."))]
  if not (named or overrides):
    return " ".join(message.split())
  flag, path = (named or overrides)[0]
  line = f"--{flag}.{path}: the config has no field {missing or path!r}"
  mean = re.search(r'Did you mean "([^"]+)"', message)
  return line + (f"; did you mean --{flag}.{mean.group(1)}?" if mean else "")


@contextlib.contextmanager
def flag_errors(prog: str, argv: Sequence[str] | None = None) -> Iterator[None]:
  """Inside, a bad flag or --config.<field> override exits 1 with one line (:func:`parse_flags`).

  For the parse in :func:`run`, and around a main's ``DEFINE_config_file``
  with a default file: ml_collections applies the overrides of `argv`
  (default sys.argv) to a default config as the flag is defined, on import.
  """
  from absl import flags  # pylint: disable=g-import-not-at-top

  argv = sys.argv if argv is None else argv
  try:
    yield
    return
  except (flags.Error, AttributeError, KeyError) as e:
    if isinstance(e, flags.Error):
      line = str(e)
      if "\n" in line:  # absl's form: the config file's own traceback, indented
        line = "\n" + "\n".join("  " + l for l in line.splitlines())
    elif _from_config_override(e):
      line = _missing_field_line(e, argv)
    else:
      raise
    if debug_requested(any(_DEBUG_FLAG.fullmatch(arg) for arg in argv[1:])):
      traceback.print_exc()
    print(f"{prog}: error: {line}", file=sys.stderr)
  sys.exit(EXIT_ERROR)


def parse_flags(argv: list[str], prog: str, flag_values=None) -> list[str]:
  """absl's flag parsing, with a bad flag or config override as one line and exit 1.

  absl's own app.parse_flags_with_usage prints a flag error in two lines, and
  lets through what ml_collections raises for an override of a field the
  config lacks (``--config.nosuch=1``: an AttributeError or KeyError, as a
  traceback). Here both are ``<prog>: error: <flag>: <reason>`` (with the
  traceback under ``--debug`` or GDC_DEBUG). An error that comes with a
  traceback of its own (a config file whose get_config fails) keeps absl's
  form; any other exception is a bug and is re-raised.
  """
  from absl import flags  # pylint: disable=g-import-not-at-top

  with flag_errors(prog, argv):
    return (flags.FLAGS if flag_values is None else flag_values)(argv)


def run(main: Callable[[list[str]], int | None], prog: str) -> None:
  """absl's app.run(main) with the error handler, --debug and quiet logs (module docstring).

  A bad flag (:func:`parse_flags`) and an app.UsageError of `main` are one
  line too, not absl's usage text.
  """
  from absl import app  # pylint: disable=g-import-not-at-top
  from absl import flags  # pylint: disable=g-import-not-at-top

  if "debug" not in flags.FLAGS:
    flags.DEFINE_bool("debug", False, f"print the traceback of an error (also: {DEBUG_ENV}=1)")

  def main_usage_as_config_error(argv):
    try:
      return main(argv)
    except app.UsageError as e:  # absl would print the module's docstring above it
      raise ConfigError(str(e)) from e

  def guarded(argv):
    fl = flags.FLAGS
    quiet_third_party_logs(verbose=fl["verbosity"].present, levels=fl.logger_levels or {})
    return handle(lambda: main_usage_as_config_error(argv), prog, debug=debug_requested(fl.debug))

  app.run(guarded, flags_parser=lambda argv: parse_flags(argv, prog))
