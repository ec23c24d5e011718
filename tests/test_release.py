"""The release recipe (experiments.recipes.release, experiments/release.py) end to end on a micro config."""

import numpy as np
import pytest

from experiments.configs import release as release_config
from gdc_jax.restoration import checkpoint
from gdc_jax.files import datasets
from gdc_jax.files import formats
from experiments.recipes import release
import tiny_dataset


pytestmark = pytest.mark.slow  # subprocess mains / processes: .ci/run runs them (-m slow)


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
  config.release.test_sets = (("", "", 2), ("meshes", "", 0))  # a one-part dataset: no 'meshes'
  config.release.heightmaps_tuning = ""
  config.release.ensemble = True
  config.init_from = "default"  # the shipped model has width 32: made to fit below
  return config


@pytest.fixture(scope="module")
def micro_release(tmp_path_factory):
  root = tmp_path_factory.mktemp("release")
  dataset = tiny_dataset.make_dataset(root / "dataset", splits=("train",) * 4 + ("val",) * 2
                                      + ("test",) * 2)
  heightmaps = root / "heightmaps"
  heightmaps.mkdir()
  formats.write_height(heightmaps / "a.npy", tiny_dataset.relief(40, 3)[0] * 3.0 + 10.0)
  config = micro_release_config(dataset)
  config.width, config.depth = 32, 8  # fine-tuned from the shipped weights
  export_dir = root / "weights" / "default"
  results = release.run_release(config, root / "work", export_dir, heightmaps)
  return results, root, config


def test_release_exports_the_model_and_its_reports(micro_release):
  results, root, config = micro_release
  export_dir = root / "weights" / "default"
  assert results["export"] == export_dir
  assert results["training"]["step"] == 2
  params, model_config, metadata = checkpoint.read_model(export_dir)
  assert (model_config.width, model_config.depth) == (32, 8)
  assert metadata["loss"] == "normal" and metadata["height_weight"] == config.height_weight
  for name in release.EXPORTED_FILES + ("results.json",):
    assert (export_dir / name).is_file(), name
  exported = formats.read_json(export_dir / "results.json")
  assert exported["step"] == 2 and sorted(exported["test"]) == ["heightmaps", "test"]
  for key in ("test", "heightmaps"):  # 'meshes' is not in this dataset: skipped
    methods = [r["method"] for r in formats.read_csv(export_dir / "test" / key / "summary.csv")]
    assert methods == ["8bit", "gaussian", "box", "gdcnet", "gdcnet_ensemble", "init"], key
    assert exported["test"][key]["images"] == (2 if key == "test" else 1)
  # the test split, never val: the report names the test images
  rows = formats.read_csv(export_dir / "test" / "test" / "per_image.csv")
  assert {r["image"] for r in rows} == {"s00006_v00", "s00007_v00"}
  assert (root / "work" / release.EXPORTED_MARKER).read_text() == f"{export_dir}\n"
  assert not [p for p in export_dir.parent.iterdir() if p.name.startswith(".")]  # no staging left


def test_a_rerun_skips_training_and_replaces_the_export(micro_release):
  results, root, config = micro_release
  export_dir = root / "weights" / "default"
  (export_dir / "stale.txt").write_text("old")
  again = release.run_release(config, root / "work", export_dir, None, skip_train=True)
  assert again["training"] is None and list(again["reports"]) == ["test"]
  assert not (export_dir / "stale.txt").exists()
  first = formats.read_csv(root / "work" / "test" / "test" / "summary.csv")
  assert np.isfinite(float(first[-1]["psnr_db"]))


def test_an_empty_dataset_dir_is_a_clear_error(tmp_path):
  config = micro_release_config("")
  with pytest.raises(datasets.DatasetError, match="config.dataset_dir is empty"):
    release.run_release(config, tmp_path / "work", tmp_path / "export")
  assert not (tmp_path / "export").exists()


def test_the_ablation_scores_on_the_release_sets_reusing_its_tunings_and_cache(micro_release):
  from experiments.recipes import ablation  # pylint: disable=g-import-not-at-top
  from gdc_jax.evaluation import comparators  # pylint: disable=g-import-not-at-top
  import ml_collections  # pylint: disable=g-import-not-at-top

  _, root, config = micro_release
  work = root / "work"
  cached = sorted(p.name for p in (work / release.BASELINE_CACHE_DIR).iterdir())
  config = ml_collections.ConfigDict(config.to_dict())
  config.ablation = ml_collections.ConfigDict({"ood_dir": "", "release_test_sets": True})
  model = comparators.checkpoint_method("normal", root / "weights" / "default")
  sets, rows, tuned = ablation.evaluate_release_sets(
      config, [model], datasets.require_dataset_dir(config, "test"), work, {"normal": "N"})
  assert [s["key"] for s in sets] == ["test"] and sets[0]["dir"] == "eval/test"
  assert {r["method"] for r in rows} == {"8bit", "gaussian", "box", "normal"}
  assert {r["label"] for r in rows if r["method"] == "normal"} == {"N"}
  assert sorted(tuned) == ["box (all)", "gaussian (all)"]
  # the release's baseline outputs were read back, none recomputed
  assert sorted(p.name for p in (work / release.BASELINE_CACHE_DIR).iterdir()) == cached
  assert (work / "eval" / "test" / "summary.csv").is_file()
