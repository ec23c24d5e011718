"""The release recipe: train on a given dataset, measure against every baseline, export.

Steps of :func:`run_release` (each resumable: a rerun skips what is finished):
  1. training: gdc_jax.train.train_and_evaluate(config, <workdir>/train) on
     config.dataset_dir (experiments.release makes it with data_gen);
  2. evaluation of the best model against the 8-bit input and the baselines
     of config.release.baselines, tuned on the val split
     (:func:`evaluate_model`): in-domain on the val split (crops centred on
     the relief) in <workdir>/eval_val and, given a folder of real height
     maps, out-of-domain (top-left crops) in <workdir>/eval_heightmaps;
  3. export (:func:`export`) to a target folder given by the caller: the
     model directory plus config.json, metrics.jsonl, results.json and the
     evaluation reports, swapped in atomically (gdc_jax.io.atomic_directory).

Config fields: the training ones (experiments/configs/default.py) and
config.release.{baselines, tune_metric, tune_crop, tune_max_images,
test_crop, test_max_images, ood_crop, ood_max_images} (experiments/configs/release.py).
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Any

import ml_collections

from gdc_jax import checkpoint
from gdc_jax import data
from gdc_jax import evaluation
from gdc_jax import io
from gdc_jax import train

TRAIN_DIR = "train"
EVAL_DIRS = ("eval_val", "eval_heightmaps")
EXPORTED_FILES = ("config.json", "metrics.jsonl", "results.json")
EXPORTED_MARKER = "EXPORTED"


def evaluate_model(config: ml_collections.ConfigDict, model_dir: Path, dataset_dir: Path,
                   workdir: Path, heightmaps_dir: Path | None = None) -> dict[str, Any]:
  """Step 2: the model against the 8-bit input and every baseline; key → evaluation report."""
  rel = config.release
  val_images = evaluation.load_split(dataset_dir, "val", int(rel.tune_crop) or None, "center",
                                     int(rel.tune_max_images) or None)
  methods = evaluation.baseline_methods(
      list(rel.baselines), tune=True, val_images=val_images, metric=rel.tune_metric,
      cache_path=workdir / evaluation.TUNED_PARAMS_JSON, source=f"{dataset_dir}:val")
  methods.append(evaluation.checkpoint_method("gdcnet", model_dir))
  test_crop, ood_crop = int(rel.test_crop) or None, int(rel.ood_crop) or None
  test_sets = [(EVAL_DIRS[0], f"in-domain: val split, {test_crop}² crops centred on the relief",
                evaluation.load_split(dataset_dir, "val", test_crop, "center",
                                      int(rel.test_max_images) or None))]
  if heightmaps_dir is not None:
    test_sets.append((EVAL_DIRS[1], f"out-of-domain: {heightmaps_dir}, top-left {ood_crop}²",
                      evaluation.load_folder(heightmaps_dir, ood_crop, "top-left",
                                             int(rel.ood_max_images) or None)))
  reports = {}
  for key, title, images in test_sets:
    report = evaluation.run(images, methods, workdir / key, title=title,
                            progress=bool(config.progress_bar))
    logging.info("%s\n%s", title, evaluation.summary_markdown(report["summary"]))
    reports[key] = report
  return reports


def export(train_dir: Path, workdir: Path, target: str | Path) -> Path:
  """Step 3: the best model, its config, log and the evaluation reports, atomically in `target`."""
  target = Path(target)
  target.parent.mkdir(parents=True, exist_ok=True)
  with io.atomic_directory(target) as staging:
    shutil.copytree(train_dir / checkpoint.BEST_MODEL_DIR, staging, dirs_exist_ok=True)
    for name in EXPORTED_FILES:
      if (train_dir / name).is_file():  # results.json only once training has finished
        shutil.copy2(train_dir / name, staging / name)
    for key in EVAL_DIRS:
      if (workdir / key).is_dir():
        shutil.copytree(workdir / key, staging / key)
  return target


def run_release(config: ml_collections.ConfigDict, workdir: str | Path, export_dir: str | Path,
                heightmaps_dir: str | Path | None = None,
                skip_train: bool = False) -> dict[str, Any]:
  """Trains (unless skip_train), evaluates and exports the release model (module docstring).

  Args:
    config: a release config with config.dataset_dir set.
    workdir: run folder (train/, eval_*/, tuned_params.json, EXPORTED).
    export_dir: where the shipped model goes (replaced as a whole).
    heightmaps_dir: a folder of real height maps for the out-of-domain test, or None.
    skip_train: evaluate and export the existing best model of <workdir>/train.

  Returns:
    {"training": train results (None when skipped), "reports": key → report,
     "export": the export folder}.
  """
  dataset_dir = data.require_dataset_dir(config, "experiments.release")
  workdir = Path(workdir).absolute()
  workdir.mkdir(parents=True, exist_ok=True)
  train_dir = workdir / TRAIN_DIR
  training = None
  if not skip_train:
    training = train.train_and_evaluate(config, str(train_dir))
    logging.info("training: %s", training)
  heightmaps = Path(heightmaps_dir) if heightmaps_dir else None
  reports = evaluate_model(config, train_dir / checkpoint.BEST_MODEL_DIR, dataset_dir, workdir,
                           heightmaps)
  target = export(train_dir, workdir, export_dir)
  io.write_text(workdir / EXPORTED_MARKER, f"{export_dir}\n")
  return {"training": training, "reports": reports, "export": target}
