"""The release recipe (gdc_jax.release, experiments/release.py) end to end on a micro config."""

import numpy as np
import pytest

from experiments.configs import release as release_config
from gdc_jax import checkpoint, data, io, release
import tiny_dataset


def micro_release_config(dataset_dir):
  """configs/release.py shrunk to seconds: width 8, depth 2, 2 steps, 32 px crops, 2 baselines."""
  config = release_config.get_config()
  config.dataset_dir = str(dataset_dir)
  for key, value in dict(width=8, depth=2, patch=32, batch=4, steps=2, warmup_steps=1,
                         eval_every=2, log_every=1, eval_crop=32, eval_max_images=2, eval_batch=2,
                         data_threads=1, progress_bar=False).items():
    setattr(config, key, value)
  config.release.baselines = ("gaussian", "box")
  config.release.tune_crop = 32
  config.release.tune_max_images = 2
  config.release.test_crop = 32
  config.release.test_max_images = 2
  config.release.ood_crop = 32
  config.release.ood_max_images = 2
  return config


@pytest.fixture(scope="module")
def micro_release(tmp_path_factory):
  root = tmp_path_factory.mktemp("release")
  dataset = tiny_dataset.make_dataset(root / "dataset")
  heightmaps = root / "heightmaps"
  heightmaps.mkdir()
  io.write_height(heightmaps / "a.npy", tiny_dataset.relief(40, 3)[0] * 3.0 + 10.0)
  config = micro_release_config(dataset)
  export_dir = root / "weights" / "default"
  results = release.run_release(config, root / "work", export_dir, heightmaps)
  return results, root, config


def test_release_exports_the_model_and_its_reports(micro_release):
  results, root, config = micro_release
  export_dir = root / "weights" / "default"
  assert results["export"] == export_dir
  assert results["training"]["step"] == 2
  params, model_config, metadata = checkpoint.load_model(export_dir)
  assert (model_config.width, model_config.depth) == (8, 2)
  assert metadata["loss"] == "normal" and metadata["height_weight"] == config.height_weight
  for name in release.EXPORTED_FILES:
    assert (export_dir / name).is_file(), name
  for key in release.EVAL_DIRS:
    methods = [r["method"] for r in io.read_csv(export_dir / key / "summary.csv")]
    assert methods == ["8bit", "gaussian", "box", "gdcnet"], key
  assert (root / "work" / release.EXPORTED_MARKER).read_text() == f"{export_dir}\n"
  assert not [p for p in export_dir.parent.iterdir() if p.name.startswith(".")]  # no staging left


def test_a_rerun_skips_training_and_replaces_the_export(micro_release):
  results, root, config = micro_release
  export_dir = root / "weights" / "default"
  (export_dir / "stale.txt").write_text("old")
  again = release.run_release(config, root / "work", export_dir, None, skip_train=True)
  assert again["training"] is None and list(again["reports"]) == ["eval_val"]
  assert not (export_dir / "stale.txt").exists()
  # eval_heightmaps of the first run is still in the workdir, and exported again
  assert (export_dir / "eval_heightmaps" / "summary.csv").is_file()
  first = io.read_csv(root / "work" / "eval_val" / "summary.csv")
  assert np.isfinite(float(first[-1]["psnr_db"]))


def test_an_empty_dataset_dir_is_a_clear_error(tmp_path):
  config = micro_release_config("")
  with pytest.raises(data.DatasetError, match="config.dataset_dir is empty"):
    release.run_release(config, tmp_path / "work", tmp_path / "export")
  assert not (tmp_path / "export").exists()
