"""The release recipe (experiments.recipes.release, experiments/release.py) end to end on a micro config."""

import os
import re
import subprocess
import sys
from pathlib import Path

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
  export_dir, reports_dir = root / "weights" / "default", root / "weights" / "default_reports"
  assert (results["export"], results["export_reports"]) == (export_dir, reports_dir)
  assert results["training"]["step"] == 2
  params, model_config, metadata = checkpoint.read_model(export_dir)
  assert (model_config.width, model_config.depth) == (32, 8)
  assert metadata["loss"] == "normal" and metadata["height_weight"] == config.height_weight
  # the model folder holds what the shipped ones do; the reports go beside it
  assert sorted(p.name for p in export_dir.iterdir()) == ["README.md", "model.json", "params"]
  assert not list(export_dir.rglob("commit_success.txt"))
  readme = (export_dir / "README.md").read_text()
  assert "](../default_reports)" in readme and "### test (2 images" in readme
  assert str(root) not in readme  # no absolute paths in a model folder
  assert sorted(p.name for p in reports_dir.iterdir()) == ["config.json", "metrics.jsonl",
                                                           "results.json", "test"]
  exported = formats.read_json(reports_dir / "results.json")
  assert exported["step"] == 2 and sorted(exported["test"]) == ["heightmaps", "test"]
  for key in ("test", "heightmaps"):  # 'meshes' is not in this dataset: skipped
    methods = [r["method"] for r in formats.read_csv(reports_dir / "test" / key / "summary.csv")]
    assert methods == ["8bit", "gaussian", "box", "gdcnet", "gdcnet_ensemble", "init"], key
    assert exported["test"][key]["images"] == (2 if key == "test" else 1)
  # the test split, never val: the report names the test images
  rows = formats.read_csv(reports_dir / "test" / "test" / "per_image.csv")
  assert {r["image"] for r in rows} == {"s00006_v00", "s00007_v00"}
  assert ((root / "work" / release.EXPORTED_MARKER).read_text()
          == f"{export_dir}\n{reports_dir}\n")
  assert not [p for p in export_dir.parent.iterdir() if p.name.startswith(".")]  # no staging left
  assert not (root / "work" / ".gdc_jax.lock").exists()


def _tree(root):
  return {p.relative_to(root).as_posix(): (p.is_dir(), None if p.is_dir() else p.read_bytes())
          for p in sorted(root.rglob("*"))}


def test_a_rerun_replaces_an_earlier_export_only_with_overwrite(micro_release):
  results, root, config = micro_release
  export_dir, reports_dir = root / "weights" / "default", root / "weights" / "default_reports"
  before = _tree(root / "weights")
  with pytest.raises(release.ExportError, match=r"a model folder already .*pass --overwrite"):
    release.run_release(config, root / "work", export_dir, None, skip_train=True)
  (export_dir / "notes.txt").write_text("mine")  # not a model's file: never deleted
  with pytest.raises(release.ExportError, match=r"also holds notes.txt, which the export would "
                                                r"delete"):
    release.run_release(config, root / "work", export_dir, None, skip_train=True, overwrite=True)
  (export_dir / "notes.txt").unlink()
  assert _tree(root / "weights") == before  # refused before any work: nothing changed

  (reports_dir / "figure.png").write_bytes(b"kept")  # the reports folder keeps what it does not get
  again = release.run_release(config, root / "work", export_dir, None, skip_train=True,
                              overwrite=True)
  assert again["training"] is None and list(again["reports"]) == ["test"]
  assert sorted(p.name for p in export_dir.iterdir()) == ["README.md", "model.json", "params"]
  assert (reports_dir / "figure.png").read_bytes() == b"kept"
  assert sorted(p.name for p in (reports_dir / "test").iterdir()) == ["test"]  # test/ replaced
  assert sorted(formats.read_json(reports_dir / "results.json")["test"]) == ["test"]
  first = formats.read_csv(root / "work" / "test" / "test" / "summary.csv")
  assert np.isfinite(float(first[-1]["psnr_db"]))
  assert not [p for p in (root / "weights").iterdir() if p.name.startswith(".")]


def test_the_export_folders_are_checked(tmp_path, monkeypatch):
  work = tmp_path / "work"
  (work / "train").mkdir(parents=True)
  precious = tmp_path / "precious"
  (precious / "photos").mkdir(parents=True)
  (precious / "thesis.txt").write_text("thesis")
  shipped = tmp_path / "gdc_jax" / "weights"
  (shipped / "default").mkdir(parents=True)
  (shipped / "default" / "model.json").write_text("{}")
  monkeypatch.setattr(release, "SHIPPED_WEIGHTS", (shipped.resolve(),))
  monkeypatch.setattr(release, "SHIPPED_REPORTS", tmp_path / "experiments" / "reports")
  before = _tree(tmp_path)
  refused = [
      (precious, {}, "an existing folder that is not a model folder (no model.json; it holds "
                     "photos/, thesis.txt)"),
      (work, {}, f"is the workdir {work.resolve()}"),
      (tmp_path, {}, "is a folder above the workdir"),
      (work / "train" / "export", {}, "overlaps"),
      (precious / "thesis.txt", {}, "is a file"),
      (shipped / "default", {"overwrite": True}, "the shipped model 'default'; pass "
                                                  "--overwrite_shipped"),
      (shipped / "default" / "x", {"overwrite_shipped": True}, "inside the shipped weights"),
      (tmp_path / "m", {"reports_dir": precious}, "not a reports folder"),
      (tmp_path / "m", {"reports_dir": tmp_path / "m" / "r"}, "give them separate folders"),
  ]
  for export_dir, kwargs, message in refused:
    with pytest.raises(release.ExportError, match=re.escape(message)):
      release.check_export(work, export_dir, **kwargs)
  assert _tree(tmp_path) == before
  assert release.check_export(work, work / "export") == (work.resolve() / "export",
                                                         work.resolve() / "export_reports")
  assert release.check_export(work, shipped / "default", overwrite_shipped=True) == (
      shipped.resolve() / "default", tmp_path / "experiments" / "reports" / "default")
  assert release.check_export(work, shipped / "new").reports.parent == (
      tmp_path / "experiments" / "reports")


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


REPO = Path(__file__).resolve().parents[1]


def _release_main(tmp_path, *args):
  """experiments.release on a dataset that does not exist: it can only get as far as its checks."""
  proc = subprocess.run(
      [sys.executable, "-m", "experiments.release", "--config", "experiments/configs/release.py",
       f"--config.dataset_dir={tmp_path / 'no_dataset'}", "--heightmaps", str(tmp_path / "no_maps"),
       *map(str, args)], cwd=REPO, env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True,
      text=True, timeout=300)
  errors_ = [line for line in proc.stderr.splitlines() if ": error: " in line]
  assert proc.returncode == 1 and len(errors_) == 1, proc.stderr[-3000:]
  assert proc.stderr.rstrip().endswith(errors_[0])
  return errors_[0]


def test_the_main_refuses_to_export_over_a_folder_the_workdir_or_the_shipped_weights(tmp_path):
  precious = tmp_path / "precious"
  (precious / "photos").mkdir(parents=True)
  (precious / "photos" / "a.jpg").write_bytes(b"jpeg")
  (precious / "thesis.txt").write_text("thesis")
  (tmp_path / "w2" / "train").mkdir(parents=True)
  (tmp_path / "w2" / "train" / "config.json").write_text("{}")
  shipped = [REPO / "gdc_jax" / "weights" / "default", REPO / "experiments" / "reports" / "default"]
  before = _tree(tmp_path), [_tree(p) for p in shipped]
  cases = [
      (("--workdir", tmp_path / "w", "--export", precious),
       f"--export {precious}: an existing folder that is not a model folder (no model.json; it "
       "holds photos/, thesis.txt), which the export would replace; pass a new folder"),
      (("--workdir", tmp_path / "w2", "--export", tmp_path / "w2"),
       f"--export {tmp_path / 'w2'}: is the workdir {(tmp_path / 'w2').resolve()}, which the "
       "export would replace"),
      (("--workdir", tmp_path / "w2", "--export", tmp_path),
       f"--export {tmp_path}: is a folder above the workdir"),
      (("--workdir", tmp_path / "w"),  # the default --export: the shipped weights
       f"--export {shipped[0]}: the shipped model 'default'; pass --overwrite_shipped"),
      (("--workdir", tmp_path / "w", "--export", shipped[0], "--overwrite"),
       f"--export {shipped[0]}: the shipped model 'default'; pass --overwrite_shipped"),
  ]
  for args, message in cases:
    line = _release_main(tmp_path, *args)
    assert line.startswith(f"experiments.release: error: {message}"), line
    assert (_tree(tmp_path), [_tree(p) for p in shipped]) == before, args  # nothing lost or made
  # --overwrite_shipped passes the export checks: the run goes on (to the missing dataset)
  line = _release_main(tmp_path, "--workdir", tmp_path / "w", "--overwrite_shipped")
  assert "no_dataset" in line and "manifest" in line, line
  assert (_tree(tmp_path), [_tree(p) for p in shipped]) == before
