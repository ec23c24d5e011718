"""Sharded generation: each shard writes its manifest part, --merge joins them.

Tiny datasets (32 px, 1 view, spp 1, procedural shapes) so that two shards
run as concurrent processes in a few seconds.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from data_gen import dataset
from gdc_jax.files import formats

REPO = Path(__file__).resolve().parents[1]
SMALL = dict(num_scenes=3, views=1, resolution=32, spp=1, test_scenes=1)
FLAGS = [f"--{k}={v}" for k, v in SMALL.items()]


def _config():
  return dataset.GenConfig.from_preset("defaults", **SMALL)


def _samples_tree(root: Path) -> dict[str, bytes]:
  return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted((root / "samples").rglob("*"))
          if p.is_file()}


def _make_dataset(*args, env=None):
  return subprocess.Popen([sys.executable, "-m", "data_gen.make_dataset", *args], cwd=REPO, env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_concurrent_shards_then_merge_equal_one_run(tmp_path):
  dataset.generate_dataset(_config(), tmp_path / "whole", progress=False)
  out = tmp_path / "sharded"
  env = {k: v for k, v in os.environ.items() if k not in dataset.SHARD_INDEX_ENV}
  # Shard 1 takes its index from a Kubernetes indexed job's variable (--shard_index not given).
  shards = [_make_dataset(f"--out={out}", *FLAGS, "--num_shards=2", "--shard_index=0", env=env),
            _make_dataset(f"--out={out}", *FLAGS, "--num_shards=2",
                          env=dict(env, JOB_COMPLETION_INDEX="1"))]
  for shard in shards:
    _, stderr = shard.communicate(timeout=300)
    assert shard.returncode == 0, stderr[-2000:]
  assert not (out / "manifest.json").exists()
  assert sorted(p.name for p in (out / dataset.PARTS_DIR).iterdir()) == [
      "shard-00000-of-00002.json", "shard-00001-of-00002.json"]
  merge = _make_dataset(f"--merge={out}")
  stdout, stderr = merge.communicate(timeout=120)
  assert merge.returncode == 0, stderr[-2000:]
  assert "4 samples in the manifest" in stdout
  assert (out / "manifest.json").read_bytes() == (tmp_path / "whole" / "manifest.json").read_bytes()
  assert _samples_tree(out) == _samples_tree(tmp_path / "whole")


def test_missing_or_unfinished_shard_fails_the_merge_and_merging_twice_is_idempotent(tmp_path):
  config = _config()
  dataset.generate_dataset(config, tmp_path / "whole", progress=False)
  out = tmp_path / "sharded"
  part = dataset.generate_dataset(config, out, shard_index=0, num_shards=2, progress=False)["manifest"]
  assert [s["id"] for s in part["samples"]] == ["s00000_v00", "s00002_v00"]
  with pytest.raises(dataset.ShardError, match=r"shard 1 of 2 has no manifest part .*"
                     r"shard-00001-of-00002\.json\): run --shard_index 1 --num_shards 2"):
    dataset.merge_manifest_parts(out)
  assert not (out / "manifest.json").exists()

  dataset.generate_dataset(config, out, shard_index=1, num_shards=2, progress=False)
  first = dataset.merge_manifest_parts(out)
  merged = (out / "manifest.json").read_bytes()
  assert merged == (tmp_path / "whole" / "manifest.json").read_bytes()
  assert dataset.merge_manifest_parts(out) == first and (out / "manifest.json").read_bytes() == merged

  # A sample of shard 1 lost after its part was written: unfinished, named.
  record = out / dataset.sample_files("s00003_v00")["record"]
  saved = record.read_bytes()
  record.unlink()
  with pytest.raises(dataset.ShardError, match=r"shard 1 of 2 is unfinished .*s00003_v00.*"
                     "--shard_index 1 --num_shards 2"):
    dataset.merge_manifest_parts(out)
  record.write_bytes(saved)

  # A part edited to another config, then parts of another sharding: errors, the manifest kept.
  path = dataset.part_path(out, 1, 2)
  good = formats.read_json(path)
  formats.write_json(path, dict(good, presets={**good["presets"], "name": "paper"}))
  with pytest.raises(dataset.ShardError, match=r"shard-00001-of-00002\.json: field 'presets' differs"):
    dataset.merge_manifest_parts(out)
  formats.write_json(path, good)
  dataset.generate_dataset(config, out, shard_index=0, num_shards=3, progress=False)
  with pytest.raises(dataset.ShardError, match=r"different shardings \(num_shards \[2, 3\]\)"):
    dataset.merge_manifest_parts(out)
  assert (out / "manifest.json").read_bytes() == merged


def test_no_parts_is_an_error(tmp_path):
  with pytest.raises(dataset.ShardError, match="no manifest parts"):
    dataset.merge_manifest_parts(tmp_path)


def test_shard_index_from_job_array_variables():
  assert dataset.shard_index_from_env({}) is None
  assert dataset.shard_index_from_env({"SLURM_ARRAY_TASK_ID": "3"}) == 3
  assert dataset.shard_index_from_env({"JOB_COMPLETION_INDEX": "0", "SLURM_ARRAY_TASK_ID": ""}) == 0
  with pytest.raises(ValueError, match="disagree"):
    dataset.shard_index_from_env({"SLURM_ARRAY_TASK_ID": "1", "JOB_COMPLETION_INDEX": "2"})
  with pytest.raises(ValueError, match="SLURM_ARRAY_TASK_ID = '-1'"):
    dataset.shard_index_from_env({"SLURM_ARRAY_TASK_ID": "-1"})


def test_sharded_run_without_an_index_is_refused_in_one_line(tmp_path):
  env = {k: v for k, v in os.environ.items() if k not in dataset.SHARD_INDEX_ENV}
  proc = _make_dataset(f"--out={tmp_path / 'ds'}", *FLAGS, "--num_shards=2", env=env)
  _, stderr = proc.communicate(timeout=120)
  assert proc.returncode == 1
  assert stderr.strip().splitlines() == [
      "data_gen.make_dataset: error: --num_shards 2 needs --shard_index (or one of "
      "SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX set)"]


def test_training_refuses_unmerged_shards_with_the_merge_command(tmp_path):
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top
  (tmp_path / "manifest.parts").mkdir()
  with pytest.raises(datasets.DatasetError, match="make_dataset --merge"):
    datasets.load_manifest(tmp_path)
