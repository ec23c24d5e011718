"""The folder lock (gdc_jax.files.locks): a second holder is refused with the first's pid; a kill frees it."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gdc_jax import errors
from gdc_jax.files import atomic
from gdc_jax.files import locks

REPO = Path(__file__).resolve().parents[1]
_HOLDER = """
import sys, time
from gdc_jax.files import locks
with locks.hold(sys.argv[1], "a test holder", name=sys.argv[2]):
  print("held", flush=True)
  time.sleep(600)
"""
_TAKER = """
import sys
from gdc_jax.files import locks
with locks.hold(sys.argv[1], "a second holder", name=sys.argv[2]):
  print("taken")
"""


def _python(code, *args, **kwargs):
  return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], cwd=REPO, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)


@pytest.fixture
def holder(tmp_path):
  """A process holding the lock of tmp_path/run (name ''), killed at the end."""
  procs = []

  def start(folder, name=""):
    proc = _python(_HOLDER, folder, name)
    procs.append(proc)
    assert proc.stdout.readline() == "held\n", proc.stderr.read()
    return proc

  yield start
  for proc in procs:
    if proc.poll() is None:
      proc.kill()
    proc.communicate()


def test_a_second_holder_is_refused_naming_the_folder_pid_and_command(tmp_path, holder):
  folder = tmp_path / "run"
  first = holder(folder)
  record = json.loads(locks.lock_path(folder).read_text())
  assert record["pid"] == first.pid and record["what"] == "a test holder"
  assert "-c" in record["command"]
  with pytest.raises(locks.LockedError) as caught:
    with locks.hold(folder, "training"):
      pytest.fail("entered a held lock")
  message = str(caught.value)
  assert message.startswith(f"{folder}: in use by a test holder (pid {first.pid}: ")
  assert f"kill {first.pid}" in message and "\n" not in message
  assert isinstance(caught.value, (errors.UserError, atomic.FormatError))
  # in another process too, and the refused one changed nothing
  before = sorted(folder.iterdir())
  proc = _python(_TAKER, folder, "")
  _, stderr = proc.communicate(timeout=60)
  assert proc.returncode != 0 and f"pid {first.pid}" in stderr
  assert sorted(folder.iterdir()) == before
  assert json.loads(locks.lock_path(folder).read_text())["pid"] == first.pid


def test_the_lock_goes_when_its_holder_is_killed(tmp_path, holder):
  folder = tmp_path / "run"
  first = holder(folder)
  os.kill(first.pid, signal.SIGKILL)
  first.wait(timeout=60)
  assert locks.lock_path(folder).is_file()  # the killed holder's record stays, unlocked
  with locks.hold(folder, "training") as path:
    assert json.loads(path.read_text())["pid"] == os.getpid()
  assert list(folder.iterdir()) == []  # the lock file goes when released


def test_named_locks_in_one_folder_are_independent(tmp_path, holder):
  folder = tmp_path / "dataset"
  holder(folder, name="shard-00000-of-00002")
  with locks.hold(folder, "shard 1", name="shard-00001-of-00002"):
    with pytest.raises(locks.LockedError, match="a test holder"):
      with locks.hold(folder, "shard 0 again", name="shard-00000-of-00002"):
        pass


def test_a_missing_folder_is_made_and_removed_again_when_left_empty(tmp_path):
  folder = tmp_path / "a" / "b"
  with locks.hold(folder, "nothing"):
    assert folder.is_dir()
  assert not (tmp_path / "a").exists()
  with locks.hold(folder, "writing"):
    (folder / "result.txt").write_text("kept")
  assert sorted(p.name for p in folder.iterdir()) == ["result.txt"]


def test_a_failing_block_releases_the_lock(tmp_path):
  with pytest.raises(ValueError):
    with locks.hold(tmp_path, "failing"):
      raise ValueError("boom")
  assert not locks.lock_path(tmp_path).exists()
  proc = _python(_TAKER, tmp_path, "")
  assert proc.communicate(timeout=60)[0] == "taken\n"


def test_holding_again_in_the_same_process_is_a_no_op(tmp_path):
  with locks.hold(tmp_path, "outer") as outer:
    with locks.hold(tmp_path, "inner") as inner:
      assert inner == outer
    assert outer.is_file()  # the inner block did not release the outer one
    proc = _python(_TAKER, tmp_path, "")
    assert proc.communicate(timeout=60)[0] == "" and proc.returncode != 0
  assert not outer.exists()


def test_a_file_where_the_folder_should_be_is_a_clear_error(tmp_path):
  (tmp_path / "run").write_text("not a folder")
  with pytest.raises(atomic.FormatError, match="a folder is needed here, but this is a file"):
    with locks.hold(tmp_path / "run" / "sub", "training"):
      pass
  assert (tmp_path / "run").read_text() == "not a folder"


def test_a_holder_that_has_not_written_its_record_yet_is_still_refused(tmp_path, monkeypatch):
  path = locks.lock_path(tmp_path)
  fd = os.open(path, os.O_RDWR | os.O_CREAT)
  code = ("import fcntl, os, sys, time\nfd = os.open(sys.argv[1], os.O_RDWR)\n"
          "fcntl.flock(fd, fcntl.LOCK_EX)\nprint('held', flush=True)\ntime.sleep(600)\n")
  proc = _python(code, path)
  try:
    assert proc.stdout.readline() == "held\n"
    monkeypatch.setattr(locks, "_READ_TRIES", 1)
    start = time.monotonic()
    with pytest.raises(locks.LockedError, match="has not said who it is"):
      with locks.hold(tmp_path, "training"):
        pass
    assert time.monotonic() - start < 5
  finally:
    proc.kill()
    proc.communicate()
    os.close(fd)


# ----------------------------------------------------------------------------
# End to end: the mains refuse a folder another run holds (issue 25, §5)

MICRO_TRAIN = ["--config", "experiments/configs/tiny.py", "--config.width=8", "--config.depth=2",
               "--config.patch=32", "--config.batch=4", "--config.warmup_steps=1",
               "--config.eval_crop=32", "--config.eval_batch=2", "--config.eval_max_images=2",
               "--config.data_threads=1", "--config.progress_bar=False"]
SMALL_DATA = ["--num_scenes=3", "--views=1", "--resolution=32", "--spp=1", "--test_scenes=1"]


def _main(module, *args):
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  return subprocess.Popen([sys.executable, "-m", module, *map(str, args)], cwd=REPO, env=env,
                          text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _refused(proc, prog, folder, holder_pid):
  """Waits for `proc`; checks it failed with one error line naming `folder` and `holder_pid`."""
  _, stderr = proc.communicate(timeout=300)
  assert proc.returncode == 1, stderr[-3000:]
  errors_ = [line for line in stderr.splitlines() if ": error: " in line]
  assert len(errors_) == 1 and stderr.rstrip().endswith(errors_[0]), stderr[-3000:]
  assert errors_[0].startswith(f"{prog}: error: {folder}: in use by "), errors_[0]
  assert f"(pid {holder_pid}" in errors_[0], errors_[0]
  return errors_[0]


def _snapshot(root: Path) -> dict[str, tuple]:
  """Every entry under `root` (hidden ones too): kind, bytes, mtime."""
  if not root.exists():
    return {}
  return {p.relative_to(root).as_posix(): (p.is_dir(), None if p.is_dir() else p.read_bytes(),
                                            p.stat().st_mtime_ns)
          for p in sorted(root.rglob("*"))}


def _temporaries(root: Path) -> list[Path]:
  return [p for p in root.rglob(".*") if ".tmp" in p.name or ".old" in p.name]


@pytest.mark.slow
def test_a_second_training_on_a_running_workdir_is_refused_naming_the_first(tmp_path):
  import tiny_dataset  # pylint: disable=g-import-not-at-top

  data = tiny_dataset.make_dataset(tmp_path / "ds")
  workdir = tmp_path / "w2"
  args = [*MICRO_TRAIN, f"--config.dataset_dir={data}", "--workdir", workdir,
          "--config.steps=100000", "--config.eval_every=5", "--config.log_every=5"]
  first = _main("experiments.train", *args)
  try:
    lock = locks.lock_path(workdir)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and first.poll() is None:  # until it holds the workdir
      try:
        if json.loads(lock.read_text())["pid"] == first.pid and (workdir / "metrics.jsonl").is_file():
          break
      except (OSError, ValueError, KeyError):
        pass
      time.sleep(0.2)
    assert first.poll() is None, first.communicate()[1][-3000:]
    second = _main("experiments.train", *args)
    line = _refused(second, "experiments.train", workdir, first.pid)
    assert "-m experiments.train" in line and "in use by training" in line
  finally:
    first.send_signal(signal.SIGTERM)  # the first run ends cleanly (exit 143)
    _, stderr = first.communicate(timeout=300)
  assert first.returncode == 143, stderr[-3000:]
  # one run's log, not two interleaved; the lock and every temporary gone
  steps = [row["step"] for row in map(json.loads, (workdir / "metrics.jsonl").read_text().splitlines())
           if row.get("split", "train") == "train"]
  assert steps == sorted(set(steps)), steps
  assert not lock.exists() and not _temporaries(workdir)


@pytest.mark.slow
def test_training_data_generation_pack_and_release_are_refused_a_held_folder(tmp_path, holder):
  import tiny_dataset  # pylint: disable=g-import-not-at-top

  data = tiny_dataset.make_dataset(tmp_path / "ds")
  workdir = tmp_path / "w"
  workdir.mkdir()
  (workdir / "notes.txt").write_text("mine")
  cases = [
      ("experiments.train", workdir, [*MICRO_TRAIN, f"--config.dataset_dir={data}", "--workdir",
                                       workdir]),
      ("data_gen.make_dataset", tmp_path / "out", ["--out", tmp_path / "out", *SMALL_DATA]),
      ("data_gen.pack", data, [data]),
      ("experiments.release", workdir, [
          "--config", "experiments/configs/release.py", f"--config.dataset_dir={data}",
          "--workdir", workdir, "--export", tmp_path / "export", "--heightmaps", tmp_path / "no"]),
  ]
  for prog, folder, args in cases:
    first = holder(folder)
    before = _snapshot(tmp_path)
    _refused(_main(prog, *args), prog, folder, first.pid)
    assert _snapshot(tmp_path) == before, prog  # nothing written, nothing removed
    first.kill()
    first.communicate()


@pytest.mark.slow
def test_a_shard_is_refused_only_by_its_own_shard(tmp_path, holder):
  out = tmp_path / "out"
  pid = holder(out, "shard-00000-of-00002").pid
  before = _snapshot(out)
  _refused(_main("data_gen.make_dataset", "--out", out, *SMALL_DATA, "--num_shards=2",
                 "--shard_index=0"), "data_gen.make_dataset", out, pid)
  assert _snapshot(out) == before
  sibling = _main("data_gen.make_dataset", "--out", out, *SMALL_DATA, "--num_shards=2",
                  "--shard_index=1")
  _, stderr = sibling.communicate(timeout=300)
  assert sibling.returncode == 0, stderr[-3000:]
  assert (out / "manifest.parts" / "shard-00001-of-00002.json").is_file()
  assert not _temporaries(out) and not locks.lock_path(out, "shard-00001-of-00002").exists()
