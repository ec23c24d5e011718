"""Every byte on disk is written atomically: temp + rename for files, sets and folders.

Every writer goes through :func:`atomic_output`: the file is written under a
temporary name in the destination folder and renamed into place, so a crash
or a kill never leaves a half-written file under the final name. Several
outputs of one run are committed together by :func:`atomic_outputs` (all
renamed, or none), a folder by :func:`atomic_directory`;
:func:`remove_stale_temporaries` clears what a killed writer left.

:class:`FormatError` (a file that cannot be read or written as asked) is the
user error of this layer; :func:`check_input_file` and
:func:`check_output_path` are the path checks every reader and writer shares.
"""

from __future__ import annotations
import contextlib
import os
import re
import secrets
import shutil
import tempfile
import time
from pathlib import Path
from gdc_jax import errors
from typing import Iterator, Sequence

class FormatError(errors.UserError, ValueError):
  """A file that cannot be read or written as asked (names file and reason)."""


def _ext(path: str | os.PathLike) -> str:
  return Path(path).suffix.lower()


def check_input_file(path: str | os.PathLike) -> Path:
  """Returns `path` as a Path after checking it is an existing regular file (says what it is)."""
  path = Path(path)
  if path.is_dir():
    raise FormatError(f"{path}: is a directory, not a file")
  if not path.exists():
    raise FormatError(f"{path}: no such file")
  if not path.is_file():
    raise FormatError(f"{path}: not a regular file")
  return path


def check_output_path(path: str | os.PathLike, allowed: tuple[str, ...] | None = None) -> Path:
  """Returns `path` as a Path after checking its folder exists and its extension."""
  path = Path(path)
  parent = path.parent if str(path.parent) else Path(".")
  if not parent.is_dir():
    raise FormatError(f"{path}: output folder {parent} does not exist")
  if allowed is not None and _ext(path) not in allowed:
    raise FormatError(
        f"{path}: unsupported output format {_ext(path)!r}; use one of {', '.join(allowed)}")
  return path


# Temporaries of atomic_outputs that are being written (temporary -> final path).
_TEMPORARIES: dict[Path, Path] = {}
STALE_TEMPORARY_AGE_S = 600.0  # a leftover older than this is a killed writer's, not a live one's


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
  """Yields a temporary path beside `path`; renames it to `path` on success.

  On any exception the temporary file is removed and `path` is untouched.
  The temporary name keeps the extension so libraries that pick a format by
  suffix (trimesh, Pillow, tifffile) still do the right thing. A `path` that
  is itself a temporary of :func:`atomic_outputs` is written in place (that
  set commits it).
  """
  path = Path(path)
  final = _TEMPORARIES.get(path.absolute())
  if final is None:
    with atomic_outputs([path]) as (tmp,):
      yield tmp
    return
  try:
    yield path
  except OSError as e:
    raise _naming(e, final if e.filename in (None, str(path)) else None) from e


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
  """Yields a temporary path beside each of `paths`; renames them all into place as a set.

  The temporaries are created first (so an unwritable folder, a name too
  long or a path that is a directory fails before any work). Nothing is
  renamed unless the block finished; while renaming, each replaced file is
  kept (a hard link) until all renames are done, and on a failure the renames
  done so far are undone. So on any exception every temporary is removed and
  every path is exactly as it was. An OSError names the final path, not the
  temporary. Temporaries are named .<stem>.XXXXXXXX.tmp<suffix> (see
  remove_stale_temporaries).
  """
  finals = [check_output_path(p) for p in paths]
  for final in finals:
    if final.is_dir():
      raise FormatError(f"{final}: is a directory, not a file to write")
  temps: list[Path] = []
  try:
    for final in finals:
      try:
        fd, tmp = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=f".tmp{final.suffix}",
                                   dir=final.parent if str(final.parent) else ".")
      except OSError as e:
        raise _naming(e, final) from e
      os.close(fd)
      temps.append(Path(tmp))
      _TEMPORARIES[temps[-1].absolute()] = final
    try:
      yield list(temps)
    except OSError as e:
      named = _TEMPORARIES.get(Path(e.filename).absolute()) if isinstance(e.filename, str) else None
      raise _naming(e, named or (finals[0] if len(finals) == 1 and not e.filename else None)) from e
    for tmp in temps:
      os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the usual permissions
    _rename_all(temps, finals)
  finally:
    for tmp in temps:
      _TEMPORARIES.pop(tmp.absolute(), None)
      with contextlib.suppress(FileNotFoundError):
        tmp.unlink()


def _rename_all(temps: list[Path], finals: list[Path]) -> None:
  """os.replace of each temporary onto its final path; all of them, or (undone) none."""
  done: list[tuple[Path, Path | None, bool]] = []  # (final, backup, backup is a link)
  try:
    for k, (tmp, final) in enumerate(zip(temps, finals)):
      backup, linked = (None, False)
      if k < len(finals) - 1 and final.exists():  # the last rename has nothing after it to fail
        backup, linked = _back_up(final)
      try:
        os.replace(tmp, final)
      except BaseException:
        if linked:
          backup.unlink()  # `final` is unchanged
        elif backup is not None:
          os.replace(backup, final)
        raise
      done.append((final, backup, linked))
  except BaseException:
    for final, backup, _ in reversed(done):
      if backup is None:
        with contextlib.suppress(FileNotFoundError):
          final.unlink()  # it did not exist before
      else:
        os.replace(backup, final)
    raise
  for _, backup, _ in done:
    if backup is not None:
      with contextlib.suppress(FileNotFoundError):
        backup.unlink()


def _back_up(path: Path) -> tuple[Path, bool]:
  """Keeps `path` under a hidden name beside it: a hard link, else (no links here) renamed."""
  while True:
    backup = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.old{path.suffix}")
    try:
      os.link(path, backup)
      return backup, True
    except FileExistsError:
      continue
    except OSError:
      os.replace(path, backup)
      return backup, False


def _naming(error: OSError, final: Path | None) -> OSError:
  """`error` as an OSError about `final` (the file the user asked for, not a temporary)."""
  if final is None or error.errno is None:
    return error
  return OSError(error.errno, error.strerror or os.strerror(error.errno), str(final))


def remove_stale_temporaries(path: str | os.PathLike,
                             older_than_s: float = STALE_TEMPORARY_AGE_S) -> list[Path]:
  """Removes what killed writers of `path` left beside it; returns what was removed.

  Only hidden entries named as this module names them for `path` go:
  files .<stem>.XXXXXXXX.tmp<suffix> and .old<suffix> (atomic_output(s)),
  folders .<name>.XXXXXXXX.tmp and .old (atomic_directory), and only those
  untouched for `older_than_s` seconds, so a concurrent writer's are safe.
  """
  path = Path(path).absolute()
  return _remove_stale(path.parent, (
      rf"\.{re.escape(path.stem)}\.[a-z0-9_]{{8}}\.(tmp|old){re.escape(path.suffix)}",
      rf"\.{re.escape(path.name)}\.[a-z0-9_]{{8}}\.(tmp|old)"), older_than_s)


def _remove_stale(folder: Path, patterns: Sequence[str], older_than_s: float) -> list[Path]:
  """Removes the entries of `folder` whose names fully match one of `patterns` (regexes)
  and that are untouched for `older_than_s` seconds; returns them."""
  compiled = [re.compile(p) for p in patterns]
  removed = []
  try:
    entries = list(os.scandir(folder))
  except OSError:
    return removed
  for entry in entries:
    if not any(p.fullmatch(entry.name) for p in compiled):
      continue
    try:
      if time.time() - entry.stat(follow_symlinks=False).st_mtime < older_than_s:
        continue
      if entry.is_dir(follow_symlinks=False):
        shutil.rmtree(entry.path)
      else:
        os.unlink(entry.path)
      removed.append(Path(entry.path))
    except OSError:
      continue  # gone already, or not ours to remove
  return removed


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, merge: bool = False) -> Iterator[Path]:
  """Yields an empty staging folder beside `path`; puts it in place on success.

  merge=False: the staging folder replaces `path` as a whole (an existing
  `path` is moved aside first and removed only after the swap succeeded; if
  the swap fails it is moved back, so `path` is the old folder or the new
  one, never a mix and never missing).
  merge=True: the entries of the staging folder are renamed into `path`
  (created if missing), its files as one set (see atomic_outputs: all or,
  undone, none); entries of `path` that the staging folder lacks stay.
  On any exception the staging folder is removed and `path` is untouched.
  """
  path = Path(path).absolute()
  if not path.parent.is_dir():
    raise FormatError(f"{path}: output folder {path.parent} does not exist")
  if path.exists() and not path.is_dir():
    raise FormatError(f"{path}: a folder is to be written here, but this is a file")
  staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
  aside = staging.with_suffix(".old")  # unique per call, like the staging name
  try:
    yield staging
    os.chmod(staging, 0o777 & ~_umask())  # mkdtemp creates 0700
    if not path.exists():
      os.replace(staging, path)
    elif merge:
      children = sorted(staging.iterdir())
      folders = [c for c in children if (path / c.name).is_dir() and not (path / c.name).is_symlink()]
      for child in folders:
        _swap_directory(child, path / child.name, aside)
      files = [c for c in children if c not in folders]
      _rename_all(files, [path / c.name for c in files])
    else:
      _swap_directory(staging, path, aside)
  finally:
    shutil.rmtree(staging, ignore_errors=True)


def _swap_directory(new: Path, target: Path, aside: Path) -> None:
  """Renames the folder `new` to the existing folder `target`, via `aside` (then removed)."""
  os.replace(target, aside)
  try:
    os.replace(new, target)
  except BaseException:
    os.replace(aside, target)
    raise
  shutil.rmtree(aside, ignore_errors=True)


def _umask() -> int:
  umask = os.umask(0)
  os.umask(umask)
  return umask
