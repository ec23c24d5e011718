"""One run per folder: an OS file lock that a second run is refused by, on one line.

    with locks.hold(workdir, "training"):
      ...  # no other process holds workdir's lock until the block ends

The lock is ``fcntl.flock`` on ``<folder>/.gdc_jax.lock``. The kernel drops it
when its holder ends, however it ends (SIGKILL and a crash included), so a
killed run never leaves a lock behind that blocks the next one. The holder
writes its pid, host, command and what it does into the file, so that a run
refused by it names them (:class:`LockedError`, raised before the refused run
writes anything). The file is removed when the block ends; the file of a
killed holder stays, unlocked, and the next run takes it over.

A folder that does not exist is created, and removed again at the end if it
is still empty (a refused or failed run leaves no empty folder behind).
Holding the same lock again in the same process (a recipe around a library
call that locks too) is a no-op. Several locks in one folder are told apart
by `name`: the shards of a sharded data_gen run write into one folder and
each locks only its own part.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import shlex
import socket
import sys
import time
from pathlib import Path
from typing import Any, Iterator

from gdc_jax.files import atomic

LOCK_FILE = ".gdc_jax.lock"
MAX_COMMAND_CHARS = 300  # of the holder's command in a refusal (a line, not a screen)
_READ_TRIES = 20  # a holder writes its record just after locking: wait up to 20 × 10 ms for it
# Lock files this process holds → how many nested `hold`s of each are open.
_HELD: dict[Path, int] = {}


class LockedError(atomic.FormatError):
  """A folder whose lock another process holds; str() names the folder, the pid and the command."""


def lock_path(folder: str | os.PathLike, name: str = "") -> Path:
  """<folder>/.gdc_jax.lock, or <folder>/.gdc_jax.<name>.lock for a named lock (absolute)."""
  return Path(folder).absolute() / (f".gdc_jax.{name}.lock" if name else LOCK_FILE)


@contextlib.contextmanager
def hold(folder: str | os.PathLike, what: str, name: str = "") -> Iterator[Path]:
  """Holds the lock of `folder` (created if missing) for the block; yields the lock file.

  Args:
    folder: the folder the run writes into (a workdir, a dataset).
    what: what the run does there ("training", "data generation"), written
      into the lock file for the message of a refused run.
    name: '' for the folder's lock, or the name of one of several locks in it.

  Raises:
    LockedError: another process holds the lock (names it: pid, command, since).
    gdc_jax.files.atomic.FormatError: `folder` is a file.
    OSError: the folder or the lock file cannot be created (e.g. no permission).
  """
  path = lock_path(folder, name)
  key = Path(os.path.realpath(path))  # one lock however the folder is spelled
  if key in _HELD:
    _HELD[key] += 1
    try:
      yield path
    finally:
      _HELD[key] -= 1
    return
  created = _make_folders(path.parent)
  try:
    fd = _acquire(path, what)
  except BaseException:
    _remove_if_empty(created)
    raise
  _HELD[key] = 1
  try:
    yield path
  finally:
    del _HELD[key]
    with contextlib.suppress(OSError):
      os.unlink(path)  # while still locked: a process that opened it meanwhile sees it gone
    os.close(fd)
    _remove_if_empty(created)


def _make_folders(folder: Path) -> list[Path]:
  """Creates `folder` and its missing parents; returns those created, outermost first."""
  missing = []
  for candidate in (folder, *folder.parents):
    if candidate.is_dir():
      break
    if candidate.exists() or candidate.is_symlink():
      raise atomic.FormatError(f"{candidate}: a folder is needed here, but this is a file")
    missing.append(candidate)
  created = []
  for candidate in reversed(missing):
    try:
      candidate.mkdir()
    except FileExistsError:
      continue  # made by someone else meanwhile: not ours to remove
    created.append(candidate)
  return created


def _remove_if_empty(created: list[Path]) -> None:
  for folder in reversed(created):
    try:
      folder.rmdir()
    except OSError:
      return  # not empty: the run wrote into it


def _acquire(path: Path, what: str) -> int:
  """The open, flock-ed lock file at `path`, with this process's record written into it."""
  while True:
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      record = _read_record(fd)
      os.close(fd)
      raise LockedError(_refusal(path, record)) from None
    except OSError as e:
      if e.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
        os.close(fd)
        raise
      logging.warning("%s: this file system has no file locks (%s); running without the lock "
                      "that keeps a second run out", path.parent, e.strerror)
      break
    try:
      current = os.stat(path)
    except FileNotFoundError:
      current = None
    opened = os.fstat(fd)
    if current is not None and (current.st_ino, current.st_dev) == (opened.st_ino, opened.st_dev):
      break
    os.close(fd)  # its holder removed it between our open and our lock: lock the new one
  os.ftruncate(fd, 0)
  os.pwrite(fd, json.dumps(_record(what)).encode() + b"\n", 0)
  return fd


def _command() -> str:
  argv = list(getattr(sys, "orig_argv", None) or [sys.executable] + sys.argv)
  if argv:
    argv[0] = os.path.basename(argv[0])
  command = " ".join(shlex.join(argv).split())  # one line, even for `python -c` code
  if len(command) <= MAX_COMMAND_CHARS:
    return command
  tail = MAX_COMMAND_CHARS // 3  # the end too: a --workdir or --out is often last
  return f"{command[:MAX_COMMAND_CHARS - tail - 3]} … {command[-tail:]}"


def _record(what: str) -> dict[str, Any]:
  return {"pid": os.getpid(), "host": socket.gethostname(), "what": what, "command": _command(),
          "since": time.strftime("%Y-%m-%d %H:%M:%S")}


def _read_record(fd: int) -> dict[str, Any] | None:
  """The holder's record in the lock file (None if it has written none yet, or an unreadable one)."""
  for _ in range(_READ_TRIES):
    try:
      record = json.loads(os.pread(fd, 4096, 0).decode())
    except (OSError, ValueError):
      record = None
    if isinstance(record, dict) and "pid" in record:
      return record
    time.sleep(0.01)
  return None


def _refusal(path: Path, record: dict[str, Any] | None) -> str:
  """The one line of a LockedError: the folder, who holds it and what to do."""
  folder = path.parent
  if record is None:
    return (f"{folder}: in use by another process (it holds {path.name} but has not said who it "
            "is); wait for it to end, or stop it, then rerun")
  pid, host = record.get("pid"), record.get("host")
  elsewhere = f" on {host}" if host and host != socket.gethostname() else ""
  stop = "stop it" if elsewhere else f"stop it (kill {pid})"
  return (f"{folder}: in use by {record.get('what', 'another run')} (pid {pid}{elsewhere}: "
          f"{record.get('command', '?')}, since {record.get('since', '?')}); wait for it to end, "
          f"or {stop}, then rerun")
