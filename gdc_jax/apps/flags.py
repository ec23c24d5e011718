"""What the subcommands of `gdc` share: the name, the errors, the flag types, the report lines.

A bad flag value is refused at parse time, naming the flag (argparse, exit
status 2); a failure afterwards is a CliError, one line '<file>: <reason>'.

Nothing here imports numpy or jax (nor the modules that do): `gdc --help` and
every `gdc <command> --help` build the whole parser from this module and
gdc_jax.apps.cli alone, so they answer at once.
"""

from __future__ import annotations

import argparse
import ast
import functools
import importlib
import importlib.util
import math
import re
import sys
from pathlib import Path

from gdc_jax import errors

PROG = "gdc"


class CliError(errors.UserError):
  """A user-facing failure; str() is '<file>: <reason>'."""


class ModelError(CliError):
  """No model to restore with: ends a whole batch, not one input."""


def warn(message: str) -> None:
  """Prints 'gdc: warning: <message>' on stderr (never silenced by -q)."""
  print(f"{PROG}: warning: {message}", file=sys.stderr)


def error_message(error: BaseException, subject: str) -> str:
  """One line '<file>: <reason>' for a known error; `subject` names the file if the error does not."""
  if isinstance(error, MemoryError):
    return (f"{subject}: out of memory; try a smaller input, --tile or --batch-size "
            "(or fewer --subdivide steps)")
  return errors.one_line(error, subject)


def number(low: float | None = None, high: float | None = None, *, low_open: bool = False,
            integer: bool = False):
  """An argparse type: a finite number in [low, high] ((low, high] if low_open), or a whole one.

  Whole numbers may be written in float notation (50e6).
  """
  def parse(text: str):
    """The flag's text as a number in number()'s bounds; argparse.ArgumentTypeError says why not."""
    try:
      value = float(text)
    except ValueError as e:
      raise argparse.ArgumentTypeError(f"not a number: {text!r}") from e
    if not math.isfinite(value):
      raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    if integer and value != int(value):
      raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}")
    if low is not None and (value < low or (low_open and value == low)):
      raise argparse.ArgumentTypeError(f"must be {'>' if low_open else '>='} {low:g}, got {text!r}")
    if high is not None and value > high:
      raise argparse.ArgumentTypeError(f"must be <= {high:g}, got {text!r}")
    return int(value) if integer else value
  return parse


positive = number(0, low_open=True)


MAX_BITS = 16  # the deepest container of an input (16-bit PNG and TIFF)
bits = number(1, MAX_BITS, integer=True)  # effective bits of an image's levels


finite = number()


@functools.cache
def _module_source(module: str) -> str:
  """The source of gdc_jax.<module>, read without importing it (only its package, empty)."""
  return Path(importlib.util.find_spec(f"gdc_jax.{module}").origin).read_text(encoding="utf-8")


def library_constant(module: str, name: str):
  """The constant `name` of gdc_jax.<module>, read from its source, without importing it.

  For the parser: the modules that own the flags' defaults and choices
  (surfaces.relief, files.formats, ...) import numpy or jax, which take
  seconds to load, and `--help` needs only their values. The constant must be
  a literal on one top-level line (`DEFAULT_BASE = 10.0  # ...`);
  tests/test_cli.py checks every one the parser reads against the imported module.
  """
  line = re.search(rf"^{name}\s*(?::[^=\n]*)?=.*$", _module_source(module), re.MULTILINE)
  try:
    return ast.literal_eval(ast.parse(line.group(0)).body[0].value)
  except (AttributeError, SyntaxError, ValueError) as e:  # no such line; not a one-line literal
    raise LookupError(f"gdc_jax.{module}.{name} is not a one-line literal of its module") from e


class LibraryDefault:
  """A flag default that lives in a module importing numpy or jax, imported only when a command runs.

  argparse prints it through str() in a command's --help (library_constant:
  read from the source); main() replaces it by the module's value after
  parsing (resolve_defaults). `gdc <command> --help` thus imports neither.
  """

  def __init__(self, module: str, name: str):
    self.module, self.name = module, name

  def value(self):
    """The default itself: gdc_jax.<module>.<name>, imported now."""
    return getattr(importlib.import_module(f"gdc_jax.{self.module}"), self.name)

  def __str__(self) -> str:
    return str(library_constant(self.module, self.name))


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
  """`args` with each LibraryDefault replaced by its module's value (after parsing, in main())."""
  for key, value in vars(args).items():
    if isinstance(value, LibraryDefault):
      setattr(args, key, value.value())
  return args


# ----------------------------------------------------------------------------
# What a command reports (stderr; -q silences the report, never a warning or an error)


def say(message: str) -> None:
  """One line on stderr, on its own line."""
  print(message, file=sys.stderr, flush=True)


def show_progress(quiet: bool) -> bool:
  """Whether to draw progress bars: not under -q, and only on a terminal (no '\\r' in logs)."""
  return not quiet and sys.stderr.isatty()


def size_text(shape) -> str:
  """'512×384' of an array shape [H, W] (width first, as image sizes are written)."""
  return f"{shape[-1]}×{shape[-2]}"


def seconds_text(seconds: float) -> str:
  """A duration for the report: '12.3 s' under 100 s, else '4.5 min'."""
  return f"{seconds:.1f} s" if seconds < 100 else f"{seconds / 60:.1f} min"


def wrote(path, details: str) -> str:
  """The report line of one output: 'gdc: wrote <path> (<details>)'."""
  return f"{PROG}: wrote {path} ({details})"
