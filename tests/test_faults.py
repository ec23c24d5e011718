"""Resume under faults: SIGKILL in a checkpoint write and in a sample, a full disk in a write.

The kills are placed, not timed: the child process patches the function
that commits a checkpoint or a file so that it SIGKILLs itself right there.
"""

import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from data_gen import dataset
from gdc_jax.restoration import checkpoint
from gdc_jax.files import formats
from gdc_jax.core import models
from gdc_jax.training import patch_store
from gdc_jax.training import train
from gdc_jax.training import train_log

import tiny_dataset

pytestmark = pytest.mark.slow  # subprocess mains / processes: .ci/run runs them (-m slow)


REPO = Path(__file__).resolve().parents[1]
RUN = dict(schedule="constant", lr=1e-3, steps=6, eval_every=2)
CPU_ENV = {**os.environ, "JAX_PLATFORMS": "cpu",
           "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir or "",
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}

# Training that SIGKILLs itself once orbax has started writing the 'latest' checkpoint of step 4
# (save() returns while its writer threads are at work).
_KILLED_IN_A_CHECKPOINT = """
import json, os, signal, sys
sys.path.insert(0, {tests!r})
import tiny_dataset
from gdc_jax.training import run_state, train
save = run_state.RunCheckpoints.save
def killing_save(self, which, step, state, progress):
  save(self, which, step, state, progress)
  if which == run_state.LATEST and step == 4:
    os.kill(os.getpid(), signal.SIGKILL)
run_state.RunCheckpoints.save = killing_save
train.train_and_evaluate(tiny_dataset.micro_config({dataset!r}, **json.loads({run!r})), {workdir!r})
"""

# Data generation that SIGKILLs itself mid-sample: committing the first sample's gray.png,
# its temporary written and not yet renamed (height.exr is in place, the rest is not).
_KILLED_IN_A_SAMPLE = """
import os, signal, sys
from gdc_jax.files import atomic
rename_all = atomic._rename_all
def killing_rename_all(temps, finals):
  if finals[0].name == "gray.png":
    os.kill(os.getpid(), signal.SIGKILL)
  rename_all(temps, finals)
atomic._rename_all = killing_rename_all
from data_gen import make_dataset
from gdc_jax import errors
sys.argv = ["make_dataset", *{argv!r}]
errors.run(make_dataset.main, "data_gen.make_dataset")
"""


def _params(workdir, config):
  state, progress = train.load_train_state(workdir, config)
  return jax.device_get(state.params), progress


def test_sigkill_in_a_checkpoint_write_resumes_to_the_uninterrupted_result(tmp_path):
  dataset_dir = tiny_dataset.make_dataset(tmp_path / "dataset")
  config = tiny_dataset.micro_config(dataset_dir, **RUN)
  killed = tmp_path / "killed"
  script = _KILLED_IN_A_CHECKPOINT.format(tests=str(REPO / "tests"), dataset=str(dataset_dir),
                                          run=json.dumps(RUN), workdir=str(killed))
  proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=CPU_ENV, capture_output=True,
                        text=True, timeout=300)
  assert proc.returncode == -9, proc.stderr[-3000:]
  latest = killed / "checkpoints" / "latest"
  # Killed mid-write: step 4 is an uncommitted temporary (4.orbax-checkpoint-tmp), step 2 is kept.
  names = sorted(p.name for p in latest.iterdir())
  assert "2" in names and "4" not in names and any(n.startswith("4.") for n in names), names

  resumed = train.train_and_evaluate(config, str(killed))
  whole = train.train_and_evaluate(config, str(tmp_path / "whole"))
  assert resumed["step"] == whole["step"] == 6
  assert resumed["final"] == pytest.approx(whole["final"], rel=1e-6)
  (a, pa), (b, pb) = _params(killed, config), _params(tmp_path / "whole", config)
  assert pa == pb
  for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  assert sorted(p.name for p in latest.iterdir()) == ["6"]  # the temporary was cleaned up
  rows = [(r["step"], r["split"]) for r in formats.read_jsonl(killed / train_log.METRICS_JSONL)]
  assert rows == [(s, split) for s in (2, 4, 6) for split in ("train", "val")]


SMALL = dict(num_scenes=3, views=1, resolution=32, spp=1, test_scenes=1)


def _tree(root: Path) -> dict[str, bytes]:
  return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
          if p.is_file() and p.name != "config.json"}


def test_sigkill_mid_sample_resumes_to_the_same_dataset(tmp_path):
  argv = [f"--out={tmp_path / 'killed'}", *(f"--{k}={v}" for k, v in SMALL.items())]
  proc = subprocess.run([sys.executable, "-c", _KILLED_IN_A_SAMPLE.format(argv=argv)], cwd=REPO,
                        env=CPU_ENV, capture_output=True, text=True, timeout=300)
  assert proc.returncode == -9, proc.stderr[-3000:]
  first = tmp_path / "killed" / "samples" / "s00000_v00"
  assert (first / "height.exr").is_file() and not (first / "gray.png").exists()
  assert [p.name for p in first.iterdir() if p.name.endswith(".tmp.png")]  # the killed write's

  config = dataset.GenConfig.from_preset("defaults", **SMALL)
  dataset.generate_dataset(config, tmp_path / "killed", progress=False)
  dataset.generate_dataset(config, tmp_path / "whole", progress=False)
  assert _tree(tmp_path / "killed") == _tree(tmp_path / "whole")


# ----------------------------------------------------------------------------
# A full disk


@contextlib.contextmanager
def _tiny_tmpfs(path: Path, size: str):
  """A tmpfs of `size` at `path` (root only; the test is skipped where mount fails)."""
  path.mkdir()
  if os.geteuid() != 0 or not shutil.which("mount"):
    pytest.skip("mounting a tmpfs needs root")
  proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                        capture_output=True, text=True, check=False)
  if proc.returncode:
    pytest.skip(f"cannot mount a tmpfs: {proc.stderr.strip()}")
  try:
    yield path
  finally:
    subprocess.run(["umount", str(path)], check=False)


def _listing(root: Path) -> list[str]:
  return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


# orbax's failed save leaves reads that end after its event loop closed (see run_state).
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_full_disk_leaves_no_partial_file_and_names_the_file(tmp_path):
  with _tiny_tmpfs(tmp_path / "disk", "256k") as disk:
    root = tiny_dataset.make_dataset(disk / "ds", resolution=32, splits=("train", "val"))
    before = _listing(disk)
    # The pack of 2 × 32² images needs ~11 kB: fill the disk to leave less.
    filler = disk / "filler"
    free = os.statvfs(disk)
    filler.write_bytes(b"\0" * (free.f_bavail * free.f_frsize - 8192))
    with pytest.raises(OSError, match=r"No space left on device") as failure:
      patch_store.pack_dataset(root)
    assert failure.value.errno == errno.ENOSPC
    assert str(root / "packed") in failure.value.filename
    assert _listing(disk) == sorted(before + ["filler"])  # no packed/, no staging folder

    # An atomic file write (a JSON record), an EXR and a model export on the full disk.
    target = disk / "big.json"
    with pytest.raises(OSError, match="No space left on device") as failure:
      formats.write_json(target, {"values": list(range(10_000))})
    assert failure.value.filename == str(target)
    with pytest.raises((OSError, RuntimeError), match="No space left on device"):
      formats.write_exr(disk / "big.exr", np.random.default_rng(0).random((256, 256), np.float32))
    model_config = models.ModelConfig.from_config(tiny_dataset.micro_config(""))
    params = models.init_params(models.make_model(model_config), jax.random.key(0), patch=8)
    with pytest.raises(OSError, match="No space left on device") as failure:
      checkpoint.save_model(disk / "model", params, model_config)
    assert failure.value.filename == str(disk / "model")
    assert _listing(disk) == sorted(before + ["filler"])


def test_a_simulated_full_disk_in_the_pack_names_the_chunk(tmp_path, monkeypatch):
  # Where no tmpfs can be mounted: a chunk is written in part, then the disk is full.
  root = tiny_dataset.make_dataset(tmp_path / "ds", resolution=32, splits=("train", "val"))
  before = _listing(tmp_path)

  def full_disk_save(path, array):
    with open(path, "wb") as f:
      f.write(array.tobytes()[:10])
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

  monkeypatch.setattr(patch_store, "_save_npy", full_disk_save)
  with pytest.raises(OSError, match="No space left on device") as failure:
    patch_store.pack_dataset(root)
  assert failure.value.filename == str(root / "packed" / "chunk-00000.height.npy")
  assert _listing(tmp_path) == before


def test_a_full_disk_in_an_exr_write_names_the_file(tmp_path):
  with _tiny_tmpfs(tmp_path / "disk", "64k") as disk:
    with pytest.raises(OSError, match="No space left on device") as failure:
      formats.write_exr(disk / "big.exr", np.random.default_rng(0).random((256, 256), np.float32))
    assert failure.value.filename == str(disk / "big.exr")
