"""Outputs of a run, checked before any work: never an input, never each other, folders writable.

Paths are compared as real files ((device, inode) of an existing path, else
the resolved path), so a symlink or hard link to an input counts as the input.
Overwriting an existing unrelated file is allowed: writers replace it only
when the whole run succeeded (gdc_jax.files.atomic).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Sequence

from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import input_policy


class OutputError(atomic.FormatError):
  """An output that would destroy an input or another output, or cannot be written where named."""


def file_key(path: Path) -> tuple:
  """What names one file: (device, inode) of an existing path, else its resolved path."""
  with contextlib.suppress(OSError):
    if path.exists():
      stat = path.stat()
      return ("file", stat.st_dev, stat.st_ino)
  return ("path", os.path.normcase(os.path.realpath(path)))


def check_outputs(inputs: Sequence[tuple[str, Path]], outputs: Sequence[tuple[str, Path]], *,
                  folders: bool = True) -> None:
  """Refuses outputs that are an input or each other, or whose folder is missing or read-only.

  inputs, outputs: (flag or argument name, path) pairs, for the messages.
  folders: also check each output's folder (off for a batch's OUTDIR, which
  is checked, and maybe created, once). Overwriting an existing unrelated
  file is allowed (it is replaced only when the whole run succeeded).
  """
  input_of = {}
  for name, path in inputs:
    input_of.setdefault(file_key(path), (name, path))
  output_of: dict[tuple, str] = {}
  for flag, path in outputs:
    key = file_key(path)
    if key in input_of:
      name, in_path = input_of[key]
      raise OutputError(f"{path}: {flag} is the input {in_path} ({name.split()[0]}); writing it would "
                     "destroy the input, choose another output name")
    if key in output_of:
      raise OutputError(f"{path}: {output_of[key]} and {flag} name the same file")
    output_of[key] = flag
    if folders:
      check_output_folder(path, path.parent if str(path.parent) else Path("."))


def check_output_folder(path: Path, parent: Path) -> None:
  """`path` goes into `parent`, which must be an existing, writable folder (else OutputError)."""
  if not parent.is_dir():
    raise OutputError(f"{path}: output folder {parent} does not exist")
  if not os.access(parent, os.W_OK | os.X_OK):
    raise OutputError(f"{path}: output folder {parent} is not writable")


def check_file_output(path: Path, allowed: tuple[str, ...] | None) -> Path:
  """`path` as a file to write: an allowed extension, not a folder; its stale temporaries removed."""
  atomic.check_output_path(path, allowed)
  if path.is_dir():
    raise OutputError(f"{path}: is a directory, not a file to write")
  atomic.remove_stale_temporaries(path)
  return path


def check_frames_folder(path: Path, source: Path, frames: int) -> None:
  """`path` as the folder of the `frames` frames of `source`: not a file, nor a file's name."""
  if path.exists() and not path.is_dir():
    raise OutputError(f"{path}: {source} has {frames} frames, which restore to a folder of frames, "
                   "but this is a file")
  if not path.exists() and path.suffix.lower() in formats.HEIGHT_EXTENSIONS + input_policy.INPUT_EXTENSIONS:
    raise OutputError(f"{path}: {source} has {frames} frames, which restore to a folder of frames; "
                   f"give a folder name (such as {path.with_suffix('')}), not a file name")
  if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
    raise OutputError(f"{path}: output folder is not writable")
  atomic.remove_stale_temporaries(path)


def check_new_folder(folder: Path) -> Path:
  """An output folder that is to be made: its parent must exist and be writable."""
  check_output_folder(folder, folder.absolute().parent)
  return folder

