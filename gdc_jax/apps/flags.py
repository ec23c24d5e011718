"""What the subcommands of `gdc` share: the name, the errors, the wording, the flag types.

A bad flag value is refused at parse time, naming the flag (argparse, exit
status 2); a failure afterwards is a CliError, one line '<file>: <reason>'.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys

from gdc_jax import errors
from gdc_jax.files import input_policy


PROG = "gdc"
# How the input policy's messages name this command's flags.
WORDING = input_policy.Wording(bits="--bits {bits}", bits_hint="--bits N to say otherwise",
                               force_hint="use --force to {action} and restore",
                               max_pixels="--max-pixels")


class CliError(errors.UserError):
  """A user-facing failure; str() is '<file>: <reason>'."""


class ModelError(CliError):
  """No model to restore with: ends a whole batch, not one input."""


def warn(message: str) -> None:
  print(f"{PROG}: warning: {message}", file=sys.stderr)


def number(low: float | None = None, high: float | None = None, *, low_open: bool = False,
            integer: bool = False):
  """An argparse type: a finite number in [low, high] ((low, high] if low_open), or a whole one.

  Whole numbers may be written in float notation (50e6).
  """
  def parse(text: str):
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


class LibraryDefault:
  """A flag default that lives in a module importing jax, read only when needed.

  argparse prints it through str() in a command's --help; main() replaces it
  by its value after parsing. `gdc --help` thus imports no jax.
  """

  def __init__(self, module: str, name: str):
    self.module, self.name = module, name

  def value(self):
    return getattr(importlib.import_module(f"gdc_jax.{self.module}"), self.name)

  def __str__(self) -> str:
    return str(self.value())


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
  for key, value in vars(args).items():
    if isinstance(value, LibraryDefault):
      setattr(args, key, value.value())
  return args

