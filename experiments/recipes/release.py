"""The release recipe: train on a given dataset, measure on the test split against tuned baselines, export.

Steps of :func:`run_release` (each resumable: a rerun skips what is finished):
  1. training: gdc_jax.training.train.train_and_evaluate(config, <workdir>/train) on
     config.dataset_dir (experiments.release makes it with data_gen); val
     chooses the step;
  2. evaluation of the best model on the TEST split, never val
     (:func:`evaluate_model`): one report per test set in <workdir>/test/<key>,
     each beside the 8-bit input, the model it was fine-tuned from
     (config.init_from, as 'init'), the self-ensemble and the baselines of
     config.release.baselines tuned on the val split of a named part:
       * config.release.test_sets = ((part, tuning part, most images), ...):
         the test split of each part of a combined dataset (e.g. reliefs of
         held-out meshes at 256², 512², 1024²; procedural reliefs; height
         maps), whole images, the first `most images` (0: all); part '' is
         the whole test split of a one-part dataset;
       * the full maps of a folder of real height maps (heightmaps_dir), as
         'heightmaps', tuned on config.release.heightmaps_tuning;
     parts the dataset does not have are skipped with a warning;
  3. export (:func:`export`) to a target folder given by the caller: the
     model directory plus config.json, metrics.jsonl, results.json (training
     results and, under "test", each set's summary) and the test reports,
     swapped in atomically (gdc_jax.files.atomic.atomic_directory).

Config fields: the training ones (experiments/configs/default.py) and
config.release.{baselines, tune_metric, tune_crop, tune_max_images, test_sets,
heightmaps_tuning, ensemble} (experiments/configs/release.py).
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path
from typing import Any

import ml_collections

from gdc_jax.restoration import model_folder
from gdc_jax.restoration import registry
from gdc_jax.files import datasets
from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import reports
from gdc_jax.evaluation import testsets
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.training import train

TRAIN_DIR = "train"
TEST_DIR = "test"
HEIGHTMAPS_SET = "heightmaps"
TEST_RESULTS_JSON = "test_results.json"
BASELINE_CACHE_DIR = "baseline_cache"  # each baseline's ĥ per test image, reused by reruns
EXPORTED_FILES = ("config.json", "metrics.jsonl")
EXPORTED_MARKER = "EXPORTED"


def _parts_with(dataset_dir: Path, splits: tuple[str, ...]) -> list[set[str]]:
  """Per split, the parts of a combined dataset with samples in it ('' for a one-part dataset)."""
  manifest = datasets.load_manifest(dataset_dir, check_files=False)
  return [{s.id.split("/", 1)[0] if "/" in s.id else "" for s in manifest.split(split)}
          for split in splits]


def _baselines_tuned_on(config, dataset_dir: Path, part: str, workdir: Path,
                        cache: dict) -> list[comparators.Method]:
  """The baselines tuned on the val split of `part` (once per part; cached in tuned_<part>.json)."""
  if part not in cache:
    rel = config.release
    val_images = datasets.load_split(dataset_dir, "val", int(rel.tune_crop) or None, "center",
                                       int(rel.tune_max_images) or None, part=part)
    methods = comparators.baseline_methods(
        list(rel.baselines), tune=True, val_images=val_images, metric=rel.tune_metric,
        cache_path=workdir / f"tuned_{part or 'all'}.json", source=f"{dataset_dir}:{part}:val")
    cache[part] = [dataclasses.replace(m, cache_dir=str(workdir / BASELINE_CACHE_DIR))
                   for m in methods]
  return cache[part]


def _models(config, model_dir: Path) -> list[comparators.Method]:
  """The trained model, its self-ensemble (config.release.ensemble) and its init model."""
  methods = [comparators.checkpoint_method("gdcnet", model_dir)]
  if config.release.ensemble:
    methods.append(comparators.checkpoint_method("gdcnet_ensemble", model_dir, ensemble=True))
  if config.init_from:
    methods.append(comparators.checkpoint_method("init", registry.model_dir(config.init_from)))
  return methods


def evaluate_model(config: ml_collections.ConfigDict, model_dir: Path | None, dataset_dir: Path,
                   workdir: Path, heightmaps_dir: Path | None = None) -> dict[str, Any]:
  """Step 2: the model on every test set against the input and tuned baselines; key → report.

  model_dir None measures the baselines alone (e.g. while the model trains):
  their results are kept in <workdir>/baseline_cache for the real run.
  """
  models = _models(config, model_dir) if model_dir is not None else []
  out_dir = workdir / (TEST_DIR if model_dir is not None else "test_baselines_only")
  by_set, results = evaluate_methods(config, models, dataset_dir, workdir, out_dir,
                                      heightmaps_dir)
  if model_dir is not None:
    formats.write_json(workdir / TEST_RESULTS_JSON, results)
  return by_set


def evaluate_methods(config: ml_collections.ConfigDict, models: list[comparators.Method],
                     dataset_dir: Path, workdir: Path, out_dir: Path,
                     heightmaps_dir: Path | None = None,
                     labels: dict[str, str] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
  """`models` and the tuned baselines on every test set of config.release (module doc, step 2).

  Baselines are tuned per part (<workdir>/tuned_<part>.json) and their
  outputs cached (<workdir>/baseline_cache); reports go to <out_dir>/<key>.
  Returns (key → report, key → {"title", "images", "tuned_on", "summary"}).
  """
  rel = config.release
  tested, tunable = _parts_with(dataset_dir, ("test", "val"))
  tuned = {}
  sets = []
  for part, tuning, max_images in rel.test_sets:
    if part not in tested or tuning not in tunable:
      logging.warning("%s: no test samples of part %r or no val samples of %r to tune on: "
                      "test set skipped", dataset_dir, part, tuning)
      continue
    images = datasets.load_split(dataset_dir, "test", None, max_images=int(max_images) or None,
                                   part=part)
    sets.append((part or TEST_DIR, f"test split of {part or 'the dataset'}, whole images",
                 tuning, images))
  if heightmaps_dir is not None:
    images = testsets.load_folder(heightmaps_dir, None)
    sets.append((HEIGHTMAPS_SET, f"full maps of {heightmaps_dir}", rel.heightmaps_tuning, images))
  by_set, results = {}, {}
  for key, title, tuning, images in sets:
    methods = _baselines_tuned_on(config, dataset_dir, tuning, workdir, tuned) + models
    title = f"{title} ({len(images)} images; baselines tuned on the val split of {tuning or 'the dataset'})"
    report = reports.run(images, methods, out_dir / key, title=title, labels=labels,
                            progress=bool(config.progress_bar))
    logging.info("%s\n%s", title, reports.summary_markdown(report["summary"], labels))
    by_set[key] = report
    results[key] = {"title": title, "images": len(images), "tuned_on": f"{tuning}:val",
                    "summary": report["summary"]}
  return by_set, results


def tuned_params(workdir: Path) -> dict[str, dict[str, Any]]:
  """'<baseline> (<part>)' → tuning entry, from the tuned_<part>.json files of a workdir."""
  out = {}
  for path in sorted(Path(workdir).glob("tuned_*.json")):
    part = path.stem[len("tuned_"):]
    for name, entry in formats.read_json(path).items():
      out[f"{name} ({part})"] = entry
  return out


def export(train_dir: Path, workdir: Path, target: str | Path) -> Path:
  """Step 3: the best model, its config, log and the evaluation reports, atomically in `target`."""
  target = Path(target)
  target.parent.mkdir(parents=True, exist_ok=True)
  with atomic.atomic_directory(target) as staging:
    shutil.copytree(train_dir / model_folder.BEST_MODEL_DIR, staging, dirs_exist_ok=True)
    for name in EXPORTED_FILES:
      if (train_dir / name).is_file():
        shutil.copy2(train_dir / name, staging / name)
    results = {}
    if (train_dir / "results.json").is_file():  # once training has finished
      results = formats.read_json(train_dir / "results.json")
    if (workdir / TEST_RESULTS_JSON).is_file():
      results["test"] = formats.read_json(workdir / TEST_RESULTS_JSON)
    if results:
      formats.write_json(staging / "results.json", results)
    if (workdir / TEST_DIR).is_dir():
      shutil.copytree(workdir / TEST_DIR, staging / TEST_DIR)
  return target


def run_release(config: ml_collections.ConfigDict, workdir: str | Path, export_dir: str | Path,
                heightmaps_dir: str | Path | None = None,
                skip_train: bool = False) -> dict[str, Any]:
  """Trains (unless skip_train), evaluates and exports the release model (module docstring).

  Args:
    config: a release config with config.dataset_dir set.
    workdir: run folder (train/, test/, tuned_<part>.json, test_results.json, EXPORTED).
    export_dir: where the shipped model goes (replaced as a whole).
    heightmaps_dir: a folder of real height maps, tested as full maps, or None.
    skip_train: evaluate and export the existing best model of <workdir>/train.

  Returns:
    {"training": train results (None when skipped), "reports": key → report,
     "export": the export folder}.
  """
  dataset_dir = datasets.require_dataset_dir(config, "experiments.release")
  workdir = Path(workdir).absolute()
  workdir.mkdir(parents=True, exist_ok=True)
  train_dir = workdir / TRAIN_DIR
  training = None
  if not skip_train:
    training = train.train_and_evaluate(config, str(train_dir))
    logging.info("training: %s", training)
  heightmaps = Path(heightmaps_dir) if heightmaps_dir else None
  by_set = evaluate_model(config, train_dir / model_folder.BEST_MODEL_DIR, dataset_dir, workdir,
                           heightmaps)
  target = export(train_dir, workdir, export_dir)
  formats.write_text(workdir / EXPORTED_MARKER, f"{export_dir}\n")
  return {"training": training, "reports": by_set, "export": target}
