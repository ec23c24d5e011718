"""Tests of data_gen.height_dataset: the on-disk format, determinism, resume (32 px maps)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from data_gen import dataset
from data_gen import height_dataset
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.core import quantize

REPO = Path(__file__).resolve().parents[1]
TINY = dict(families=("fbm", "stamps", "panels", "wood"), num_maps=5, test_maps=2, resolution=32)


def _tree(root: Path) -> dict[str, bytes]:
  return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_dataset_loads_with_splits_files_and_records(tmp_path):
  result = height_dataset.write_height_dataset(tmp_path / "h", seed=3, progress=False, **TINY)
  assert result["generated"] == 7 and result["skipped"] == 0
  manifest = datasets.load_manifest(tmp_path / "h")
  assert manifest.resolution == 32
  assert [s.id for s in manifest.split("train")] == [f"s0000{k}_v00" for k in range(4)]
  assert [s.id for s in manifest.split("val")] == ["s00004_v00"]
  assert [s.id for s in manifest.split("test")] == ["s00005_v00", "s00006_v00"]
  for k, sample in enumerate(manifest.samples):
    height, mask = datasets.read_sample(sample)
    assert height.shape == (32, 32) and mask.all()
    np.testing.assert_array_equal(pictures.read_raster(sample.gray), quantize.to_uint(height))
    record = formats.read_json(sample.record)
    assert record["family"] == TINY["families"][k % 4] and record["params"]
    assert record["fit"]["span"] >= 40.0 and record["stats"]["slope_p50"] >= 0.0
    height_again, _ = height_dataset.make_map(height_dataset.HeightConfig(seed=3, **TINY), k)
    np.testing.assert_array_equal(height, height_again)  # the EXR holds the float truth exactly


def test_same_seed_gives_byte_identical_folders(tmp_path):
  for name in ("a", "b"):
    height_dataset.write_height_dataset(tmp_path / name, seed=1, progress=False, **TINY)
  height_dataset.write_height_dataset(tmp_path / "c", seed=2, progress=False, **TINY)
  a, b, c = (_tree(tmp_path / n) for n in "abc")
  assert a == b
  assert a["samples/s00000_v00/height.exr"] != c["samples/s00000_v00/height.exr"]


def test_interrupted_run_resumes_to_the_same_folder(tmp_path):
  config = height_dataset.HeightConfig(seed=4, **TINY)
  height_dataset.generate_height_dataset(config, tmp_path / "whole", progress=False)

  class Stop(Exception):
    pass

  def stop_after_three(sid):
    if sid == "s00002_v00":
      raise Stop

  with pytest.raises(Stop):
    height_dataset.generate_height_dataset(config, tmp_path / "cut", progress=False,
                                           on_sample=stop_after_three)
  (tmp_path / "cut" / "samples" / "s00003_v00").mkdir()
  (tmp_path / "cut" / "samples" / "s00003_v00" / ".height.x.tmp.exr").write_bytes(b"partial")
  result = height_dataset.generate_height_dataset(config, tmp_path / "cut", progress=False)
  assert result["skipped"] == 3 and result["generated"] == 4
  assert _tree(tmp_path / "cut") == _tree(tmp_path / "whole")
  again = height_dataset.generate_height_dataset(config, tmp_path / "cut", progress=False)
  assert again["generated"] == 0 and again["skipped"] == 7


def test_rerun_with_another_config_is_refused(tmp_path):
  height_dataset.write_height_dataset(tmp_path / "h", progress=False, **TINY)
  with pytest.raises(ValueError, match="different config"):
    height_dataset.write_height_dataset(tmp_path / "h", progress=False, **dict(TINY, resolution=64))


def test_bad_config_names_the_problem():
  with pytest.raises(ValueError, match="lava"):
    height_dataset.HeightConfig(families=("fbm", "lava"))
  with pytest.raises(ValueError, match="span_min"):
    height_dataset.HeightConfig(span_min=100.0, span_max=50.0)


def test_combines_with_other_parts_into_one_manifest(tmp_path):
  height_dataset.write_height_dataset(tmp_path / "terrain", families=("eroded", "ridged"), num_maps=2,
                                      test_maps=0, resolution=32, progress=False)
  height_dataset.write_height_dataset(tmp_path / "textures", families=("rivets", "stone"), num_maps=2,
                                      test_maps=1, resolution=64, progress=False)
  dataset.combine_datasets(tmp_path, ["terrain", "textures"])
  manifest = datasets.load_manifest(tmp_path)
  assert manifest.resolution == 64 and len(manifest.samples) == 5
  assert {s.scene for s in manifest.samples} == {0, 1, 2, 3, 4}  # scenes renumbered per part
  assert len(manifest.split("test")) == 1


def test_sharded_runs_fill_the_same_folder(tmp_path):
  config = height_dataset.HeightConfig(seed=5, **TINY)
  parts = [height_dataset.generate_height_dataset(config, tmp_path / "s", shard_index=shard,
                                                   num_shards=2, progress=False)
           for shard in (0, 1)]
  assert sum(len(p["manifest"]["samples"]) for p in parts) == 7
  assert not (tmp_path / "s" / "manifest.json").exists()  # shards write parts only
  with pytest.raises(dataset.ShardError, match="shard 1 of 2"):
    (tmp_path / "s" / "manifest.parts" / "shard-00001-of-00002.json").rename(tmp_path / "part1")
    dataset.merge_manifest_parts(tmp_path / "s")
  (tmp_path / "part1").rename(tmp_path / "s" / "manifest.parts" / "shard-00001-of-00002.json")
  dataset.merge_manifest_parts(tmp_path / "s")
  height_dataset.generate_height_dataset(config, tmp_path / "one", progress=False)
  sharded = {k: v for k, v in _tree(tmp_path / "s").items() if not k.startswith("manifest.parts/")}
  assert sharded == _tree(tmp_path / "one")


def test_main(tmp_path):
  out = tmp_path / "h"
  cmd = [sys.executable, "-m", "data_gen.height_dataset", f"--out={out}", "--num_maps=2",
         "--test_maps=1", "--resolution=32", "--families=fbm,rivets"]
  proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr[-2000:]
  manifest = formats.read_json(out / "manifest.json")
  assert [s["split"] for s in manifest["samples"]] == ["train", "val", "test"]  # 2 maps: 1 val
  assert manifest["presets"]["config"]["families"] == ["fbm", "rivets"]
