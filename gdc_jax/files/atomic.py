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
import hashlib
import os
from pathlib import Path
import re
import secrets
import shutil
import tempfile
import time
from typing import Iterator, Sequence

from gdc_jax import errors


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
  """Returns `path` as a Path after checking its folder exists, its name's length and extension."""
  path = Path(path)
  parent = path.parent if str(path.parent) else Path(".")
  if not parent.is_dir():
    raise FormatError(f"{path}: output folder {parent} does not exist")
  _check_name_length(path, parent)
  if allowed is not None and _ext(path) not in allowed:
    raise FormatError(
        f"{path}: unsupported output format {_ext(path)!r}; use one of {', '.join(allowed)}")
  return path


# Temporaries of atomic_outputs that are being written (temporary -> final path).
_TEMPORARIES: dict[Path, Path] = {}
# A leftover named without its writer's pid (by gdc_jax before pids were recorded), or on a
# system where liveness cannot be asked, is a killed writer's once untouched this long.
STALE_TEMPORARY_AGE_S = 600.0


# ----------------------------------------------------------------------------
# Names of temporaries: .<key>.<pid>-XXXXXXXX.tmp<suffix> beside a file, .<key>.<pid>-XXXXXXXX.tmp
# beside a folder (.old for what is kept aside). <key> is the file's stem (the folder's name),
# or, where the name is too long to carry the additions, a prefix of it, '~' and a hash of it;
# <pid> says whose it is, so a leftover goes as soon as its writer is gone.

_RANDOM_CHARS = 8  # tempfile's random part (and secrets.token_hex(4)'s)
_PID_ROOM = 10  # digits kept for a pid in a shortened name (Linux pids have at most 7)
_FALLBACK_NAME_MAX = 255


def _name_max(folder: Path) -> int:
  try:
    return int(os.pathconf(folder, "PC_NAME_MAX"))
  except (OSError, ValueError, AttributeError):
    return _FALLBACK_NAME_MAX


def _short_key(name: str, tail: str, folder: Path) -> str:
  """A prefix of `name`, '~' and a hash of `name`: leaves room for the pid, the random part, `tail`."""
  digest = hashlib.sha256(os.fsencode(name)).hexdigest()[:8]
  room = (_name_max(folder) - len(os.fsencode(f"..{'9' * _PID_ROOM}-{'x' * _RANDOM_CHARS}{tail}"))
          - 1 - len(digest))
  prefix = name
  while prefix and len(os.fsencode(prefix)) > room:
    prefix = prefix[:-1]
  return f"{prefix}~{digest}"


def _writer_key(name: str, tail: str, folder: Path) -> str:
  """The <key> of this process's temporary for `name` (the whole name when it fits)."""
  whole = f".{name}.{os.getpid()}-{'x' * _RANDOM_CHARS}{tail}"
  return name if len(os.fsencode(whole)) <= _name_max(folder) else _short_key(name, tail, folder)


def _writer_prefix(name: str, tail: str, folder: Path) -> str:
  """The start of this process's temporary name for `name`, up to its random part."""
  return f".{_writer_key(name, tail, folder)}.{os.getpid()}-"


def _temporary_patterns(name: str, suffix: str, folder: Path) -> list[tuple[re.Pattern, bool]]:
  """(regex, names a pid) of the temporaries of `name` + `suffix` (tmp and old), every form."""
  tail = rf"\.(?:tmp|old){re.escape(suffix)}"
  keys = dict.fromkeys((name, _short_key(name, f".tmp{suffix}", folder)))
  return ([(re.compile(rf"\.{re.escape(key)}\.(\d+)-[a-z0-9_]{{{_RANDOM_CHARS}}}{tail}"), True)
           for key in keys]
          + [(re.compile(rf"\.{re.escape(name)}\.[a-z0-9_]{{{_RANDOM_CHARS}}}{tail}"), False)])


def _check_name_length(path: Path, folder: Path) -> None:
  """Refuses a name longer than the folder's file system takes (its temporaries always fit)."""
  length, most = len(os.fsencode(path.name)), _name_max(folder)
  if length > most:
    raise FormatError(f"{path}: file name too long ({length} bytes; the file system takes "
                      f"at most {most})")


def _writer_running(pid: int) -> bool:
  """Whether process `pid` (a temporary's writer) is running on this machine."""
  if pid == os.getpid():
    return True
  if pid <= 0:
    return False
  try:
    os.kill(pid, 0)  # signal 0: asks only whether it exists
  except (ProcessLookupError, OverflowError):
    return False
  except OSError:  # EPERM: another user's process, running
    return True
  return True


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
  temporary. Temporaries are named .<stem>.<pid>-XXXXXXXX.tmp<suffix>, the
  stem shortened (with a hash of it) where the name would be too long for
  the file system (see remove_stale_temporaries).
  """
  finals = [check_output_path(p) for p in paths]
  for final in finals:
    if final.is_dir():
      raise FormatError(f"{final}: is a directory, not a file to write")
  temps: list[Path] = []
  try:
    for final in finals:
      try:
        folder = final.parent if str(final.parent) else Path(".")
        tail = f".tmp{final.suffix}"
        fd, tmp = tempfile.mkstemp(prefix=_writer_prefix(final.stem, tail, folder), suffix=tail,
                                   dir=folder)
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
  prefix = _writer_prefix(path.stem, f".old{path.suffix}", path.parent)
  while True:
    backup = path.with_name(f"{prefix}{secrets.token_hex(_RANDOM_CHARS // 2)}.old{path.suffix}")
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

  Only hidden entries named as this module names them for `path` go: files
  .<stem>.<pid>-XXXXXXXX.tmp<suffix> and .old<suffix> (atomic_output(s)),
  folders .<name>.<pid>-XXXXXXXX.tmp and .old (atomic_directory), the
  shortened forms of long names included, and only those whose writer (the
  process <pid>) is no longer running: a killed run's leftovers go on the
  next run at once, a concurrent writer's stay. Names without a pid (older
  versions), and every name where liveness cannot be asked (Windows), go
  when untouched for `older_than_s` seconds.
  """
  path = Path(path).absolute()
  folder = path.parent
  patterns = (_temporary_patterns(path.stem, path.suffix, folder)
              + _temporary_patterns(path.name, "", folder))
  return _remove_stale(folder, patterns, older_than_s)


def _remove_stale(folder: Path, patterns: Sequence[tuple[re.Pattern, bool]],
                  older_than_s: float) -> list[Path]:
  """Removes the entries of `folder` whose names fully match one of `patterns` and whose writer
  is gone (the pid the pattern's group names is not running; patterns without one: untouched
  for `older_than_s` seconds); returns them."""
  removed = []
  try:
    entries = list(os.scandir(folder))
  except OSError:
    return removed
  ask_pid = os.name == "posix"
  for entry in entries:
    match, by_pid = next(((m, named) for p, named in patterns if (m := p.fullmatch(entry.name))),
                         (None, False))
    if match is None:
      continue
    try:
      if by_pid and ask_pid:
        if _writer_running(int(match.group(1))):
          continue
      elif time.time() - entry.stat(follow_symlinks=False).st_mtime < older_than_s:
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
  _check_name_length(path, path.parent)
  staging = Path(tempfile.mkdtemp(prefix=_writer_prefix(path.name, ".tmp", path.parent),
                                  suffix=".tmp", dir=path.parent))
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
