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
  3. export (:func:`export`): the model folder (model.json, params/ and a
     README.md with the test tables: what gdc_jax/weights/<name>/ holds) to
     the export folder, and the reports (config.json, metrics.jsonl,
     results.json with the training results and, under "test", each set's
     summary, test/<set>/) to the reports folder: by default
     experiments/reports/<name> for the shipped gdc_jax/weights/<name>, else
     <export>_reports beside the export (:func:`default_reports_dir`). Both
     are staged and put in place together (gdc_jax.files.atomic).

The export folders are checked before any work (:func:`check_export`): each
must be new, or (with overwrite) an earlier export: a model folder (its
model.json) holding nothing but a model folder's entries, a reports folder
(its results.json or metrics.jsonl); the shipped weights only with
overwrite_shipped. Never the workdir, a folder above it or one the run reads
or writes (train/, test/, data/, the dataset, the height maps, the init
model); inside the workdir is fine (<workdir>/export). The model folder is
replaced as a whole; in the reports folder the export's entries are replaced
and others (scripts, figures) stay. One release per workdir at a time
(gdc_jax.files.locks).

Config fields: the training ones (experiments/configs/default.py) and
config.release.{baselines, tune_metric, tune_crop, tune_max_images, test_sets,
heightmaps_tuning, ensemble} (experiments/configs/release.py).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import ml_collections

from gdc_jax import errors
from gdc_jax.core import models
from gdc_jax.restoration import model_folder
from gdc_jax.restoration import registry
from gdc_jax.files import datasets
from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import reports
from gdc_jax.evaluation import testsets
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import locks
from gdc_jax.training import train
from gdc_jax.training import train_log

TRAIN_DIR = "train"
TEST_DIR = "test"
DATA_DIR = "data"  # the dataset experiments.release makes (data_gen/ensure.py)
HEIGHTMAPS_SET = "heightmaps"
TEST_RESULTS_JSON = "test_results.json"
BASELINE_CACHE_DIR = "baseline_cache"  # each baseline's ĥ per test image, reused by reruns
BASELINES_ONLY_DIR = "test_baselines_only"  # evaluate_model's reports without a model
EXPORTED_MARKER = "EXPORTED"  # <workdir>/EXPORTED: the export folder and the reports folder

# Step 3, the export: the model folder, and its reports beside the repository's or the user's.
REPO = Path(__file__).resolve().parents[2]
SHIPPED_WEIGHTS = tuple(dict.fromkeys(  # the installed package's and this checkout's
    (registry.WEIGHTS_DIR.resolve(), (REPO / "gdc_jax" / "weights").resolve())))
SHIPPED_REPORTS = REPO / "experiments" / "reports"  # <name>/: the reports of gdc_jax/weights/<name>
REPORTS_SUFFIX = "_reports"  # <export>_reports: the default reports folder of any other export
README = "README.md"
MODEL_ENTRIES = (model_folder.MODEL_JSON, model_folder.PARAMS_DIR, README, model_folder.REFINE_JSON)
REPORT_FILES = (train.CONFIG_JSON, train_log.METRICS_JSONL)  # copied from <workdir>/train
RESULTS_JSON = train.RESULTS_JSON
# What exports before the reports were split off put in the model folder too (replaced as well).
OLD_EXPORT_ENTRIES = REPORT_FILES + (RESULTS_JSON, TEST_DIR)
ORBAX_LEFTOVERS = ("commit_success.txt",)  # orbax's write marker: not needed to read the params
# The folders of a release workdir that the run reads or writes: an export overlapping one is refused.
RUN_FOLDERS = (TRAIN_DIR, TEST_DIR, DATA_DIR, BASELINE_CACHE_DIR, BASELINES_ONLY_DIR)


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
  """The trained model (named by its architecture: 'gdcnet', 'unet'), its self-ensemble
  (config.release.ensemble), its init model, and the models of config.release.compare_with.

  compare_with: shipped names or model folders measured beside it as 'shipped_<name>' (e.g.
  ('default',): the default a new architecture must beat; a folder: its own name).
  """
  name = config.architecture
  methods = [comparators.checkpoint_method(name, model_dir)]
  if config.release.ensemble:
    methods.append(comparators.checkpoint_method(f"{name}_ensemble", model_dir, ensemble=True))
  if config.init_from:
    methods.append(comparators.checkpoint_method("init", registry.model_dir(config.init_from)))
  for other in config.release.get("compare_with", ()):
    label = f"shipped_{other}" if other in registry.SHIPPED_MODELS else Path(other).name
    methods.append(comparators.checkpoint_method(label, registry.model_dir(other)))
  return methods


def evaluate_model(config: ml_collections.ConfigDict, model_dir: Path | None, dataset_dir: Path,
                   workdir: Path, heightmaps_dir: Path | None = None) -> dict[str, Any]:
  """Step 2: the model on every test set against the input and tuned baselines; key → report.

  model_dir None measures the baselines alone (e.g. while the model trains):
  their results are kept in <workdir>/baseline_cache for the real run.
  """
  models = _models(config, model_dir) if model_dir is not None else []
  out_dir = workdir / (TEST_DIR if model_dir is not None else BASELINES_ONLY_DIR)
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


class ExportError(errors.ConfigError):
  """An export folder that would lose data or the run's own files; str() names it and the way out."""


class ExportTargets(NamedTuple):
  """Where step 3 writes: the model folder and the reports folder (absolute, resolved)."""
  model: Path
  reports: Path


def _shipped_root(path: Path) -> Path | None:
  """The shipped weights folder (gdc_jax/weights) that `path` is in or at, or None."""
  for root in SHIPPED_WEIGHTS:
    if path == root or root in path.parents:
      return root
  return None


def default_reports_dir(export_dir: str | os.PathLike) -> Path:
  """experiments/reports/<name> for the shipped gdc_jax/weights/<name>, else <export>_reports."""
  export_dir = Path(export_dir).resolve()
  if _shipped_root(export_dir) == export_dir.parent:
    return SHIPPED_REPORTS.resolve() / export_dir.name
  return export_dir.with_name(export_dir.name + REPORTS_SUFFIX)


def _overlap(a: Path, b: Path) -> bool:
  return a == b or a in b.parents or b in a.parents


def _listing(folder: Path, names: Sequence[str] | None = None, most: int = 4) -> str:
  names = sorted(names if names is not None else (p.name for p in folder.iterdir()))
  shown = [f"{n}/" if (folder / n).is_dir() else n for n in names[:most]]
  return ", ".join(shown) + (f" and {len(names) - most} more" if len(names) > most else "")


def export_keep(config: ml_collections.ConfigDict,
                heightmaps_dir: str | os.PathLike | None = None) -> dict[Path, str]:
  """The folders outside the workdir that a release reads (folder → what it is): not to export over."""
  keep = {}
  if config.dataset_dir:
    keep[Path(config.dataset_dir)] = "the dataset (config.dataset_dir)"
  if heightmaps_dir:
    keep[Path(heightmaps_dir)] = "the height maps tested (--heightmaps)"
  if config.init_from:
    try:
      keep[registry.model_dir(config.init_from)] = (
          f"the model this run starts from (config.init_from = {config.init_from!r}; copy it "
          "elsewhere and start from the copy)")
    except (OSError, errors.UserError):
      pass  # the training names it
  return keep


def check_export(workdir: str | os.PathLike, export_dir: str | os.PathLike,
                 reports_dir: str | os.PathLike | None = None, *, overwrite: bool = False,
                 overwrite_shipped: bool = False,
                 keep: dict[Path, str] | None = None) -> ExportTargets:
  """The folders of step 3, checked before any work (module docstring); ExportError if not fit.

  Args:
    workdir: the release workdir.
    export_dir: the model folder to write (--export).
    reports_dir: the reports folder (--reports); None: default_reports_dir(export_dir).
    overwrite: an existing model folder and reports folder (an earlier export) may be replaced.
    overwrite_shipped: the shipped weights gdc_jax/weights/<name> (and
      experiments/reports/<name>) may be replaced; implies overwrite.
    keep: other folders the run reads (export_keep): folder → what it is.

  Returns:
    the two folders, resolved.
  """
  workdir = Path(workdir).resolve()
  model = Path(export_dir).resolve()
  reports = Path(reports_dir).resolve() if reports_dir else default_reports_dir(model)
  shown = {model: f"--export {export_dir}",
           reports: f"--reports {reports_dir}" if reports_dir else f"--reports (default) {reports}"}
  overwrite = overwrite or overwrite_shipped
  protected = {workdir / name: f"the run's {name}/" for name in RUN_FOLDERS}
  protected.update({Path(p).resolve(): what for p, what in (keep or {}).items()})
  for path in (model, reports):
    flag = shown[path]
    if path == workdir or path in workdir.parents:
      where = "the workdir" if path == workdir else "a folder above the workdir"
      raise ExportError(f"{flag}: is {where} {workdir}, which the export would replace; pass a "
                        f"new folder (one inside the workdir, such as {workdir / 'export'}, is "
                        "fine)")
    for folder, what in protected.items():
      if _overlap(path, folder):
        raise ExportError(f"{flag}: overlaps {folder}, {what}, which the release reads or writes; "
                          "pass another folder")
    _check_writable(path, flag)
  if _overlap(model, reports):
    raise ExportError(f"{shown[reports]}: overlaps {shown[model]}; give them separate folders")
  _check_model_folder(model, shown[model], overwrite, overwrite_shipped)
  _check_reports_folder(reports, shown[reports], overwrite, overwrite_shipped)
  return ExportTargets(model, reports)


def _check_writable(path: Path, flag: str) -> None:
  """The first existing folder of `path` (or, if it exists, its parent) is a folder we can write in."""
  if path.exists() and not path.is_dir():
    raise ExportError(f"{flag}: {path} is a file; the export writes a folder there")
  existing = path.parent
  while not existing.exists():
    existing = existing.parent
  if not existing.is_dir():
    raise ExportError(f"{flag}: {existing} is a file, not a folder")
  if not os.access(existing, os.W_OK | os.X_OK):
    raise ExportError(f"{flag}: cannot write in {existing} (permission denied)")


def _is_empty(path: Path) -> bool:
  return not path.exists() or not any(path.iterdir())


def _check_model_folder(path: Path, flag: str, overwrite: bool, overwrite_shipped: bool) -> None:
  root = _shipped_root(path)
  if root is not None and path.parent != root:
    raise ExportError(f"{flag}: inside the shipped weights {root}; a model goes in {root}/<name>, "
                      "or elsewhere")
  if _is_empty(path):
    return
  if not (path / model_folder.MODEL_JSON).is_file():
    raise ExportError(f"{flag}: an existing folder that is not a model folder (no "
                      f"{model_folder.MODEL_JSON}; it holds {_listing(path)}), which the export "
                      "would replace; pass a new folder")
  foreign = [p.name for p in path.iterdir() if p.name not in MODEL_ENTRIES + OLD_EXPORT_ENTRIES]
  if foreign:
    raise ExportError(f"{flag}: a model folder, but it also holds {_listing(path, foreign)}, which "
                      "the export would delete; move that out first, or pass a new folder")
  if root is not None and not overwrite_shipped:
    raise ExportError(f"{flag}: the shipped model {path.name!r}; pass --overwrite_shipped to "
                      f"replace it (and its reports in {default_reports_dir(path)}), or --export "
                      "a new folder")
  if not overwrite:
    raise ExportError(f"{flag}: a model folder already ({model_folder.MODEL_JSON}; an earlier "
                      "export?); pass --overwrite to replace it, or a new folder")


def _check_reports_folder(path: Path, flag: str, overwrite: bool, overwrite_shipped: bool) -> None:
  if _is_empty(path):
    return
  if not any((path / name).is_file() for name in (RESULTS_JSON, train_log.METRICS_JSONL)):
    raise ExportError(f"{flag}: an existing folder that is not a reports folder (no {RESULTS_JSON} "
                      f"or {train_log.METRICS_JSONL}; it holds {_listing(path)}); pass another "
                      "--reports folder")
  shipped = path == SHIPPED_REPORTS.resolve() or SHIPPED_REPORTS.resolve() in path.parents
  if shipped and not overwrite_shipped:
    raise ExportError(f"{flag}: the reports of a shipped model; pass --overwrite_shipped to "
                      "replace them, or another --reports folder")
  if not overwrite:
    raise ExportError(f"{flag}: the reports of an earlier export already; pass --overwrite to "
                      f"replace them (their {', '.join(REPORT_FILES + (RESULTS_JSON, TEST_DIR))}; "
                      "other files stay), or another --reports folder")


def model_readme(name: str, model: dict[str, Any], train_config: dict[str, Any],
                 results: dict[str, Any], reports_link: str) -> str:
  """The README.md of an exported model folder: what it is, how to use it, its test tables."""
  arch, meta = model.get("model", {}), model.get("metadata", {})
  what = models.describe(arch)
  if arch.get("bounded"):
    what += ", bounded output"
  what += f"; loss {meta.get('loss')}"
  if meta.get("height_weight"):
    what += f" + {meta['height_weight']} × height"
  init = train_config.get("init_from")
  if init:  # a shipped name, or only the folder's name (no absolute paths in a shipped README)
    what += f"; fine-tuned from {init if init in registry.SHIPPED_MODELS else Path(init).name}"
  lines = [f"# {name}: weights made by experiments.release", "", what + "."]
  val = meta.get("metrics") or {}
  if val.get("psnr_db") is not None:
    of = f" of {results['step']}" if "step" in results else ""
    lines.append(f"Best validation at step {meta.get('step')}{of}: PSNR "
                 f"{val['psnr_db']:.2f} dB, capped mean normal error "
                 f"{val.get('capped_mean_deg') or float('nan'):.2f}°.")
  lines += ["", "```", f"gdc restore input.png -o heights.exr --checkpoint path/to/{name}", "```",
            "", f"or in Python `gdc_jax.restore(gray, model=\"path/to/{name}\")`."]
  tests = results.get("test") or {}
  if tests:
    lines += ["", "## Test split (never val: val chose the step and tuned the baselines)"]
  for key, entry in tests.items():
    lines += ["", f"### {key} ({entry.get('images')} images; baselines tuned on "
                  f"{entry.get('tuned_on')})", "", reports.summary_markdown(entry["summary"])]
  lines += ["", f"The run's config, training log, results and test reports (per-image rows, lit "
                f"close-ups): [{reports_link}]({reports_link})."]
  return "\n".join(lines) + "\n"


def export(train_dir: Path, workdir: Path, target: str | Path,
           reports_dir: str | Path | None = None) -> ExportTargets:
  """Step 3: the best model to `target` and its reports to `reports_dir` (check_export them first).

  `target` is replaced as a whole by model.json and params/ of
  <train_dir>/best_model (without orbax's commit marker) and a README.md
  (model_readme). `reports_dir` (default: default_reports_dir(target)) gets
  config.json and metrics.jsonl of the training, results.json (training
  results and, under "test", each set's summary) and test/<set> of each set
  in results.json (test/ replaced); entries of it the export does not write
  stay. Both are written in staging folders first; nothing changes unless
  both are complete.
  """
  target = Path(target).absolute()
  reports_dir = Path(reports_dir).absolute() if reports_dir else default_reports_dir(target)
  best = model_folder.resolve_model_dir(train_dir / model_folder.BEST_MODEL_DIR)
  results = {}
  if (train_dir / RESULTS_JSON).is_file():  # once training has finished
    results = formats.read_json(train_dir / RESULTS_JSON)
  if (workdir / TEST_RESULTS_JSON).is_file():
    results["test"] = formats.read_json(workdir / TEST_RESULTS_JSON)
  config = (formats.read_json(train_dir / train.CONFIG_JSON)
            if (train_dir / train.CONFIG_JSON).is_file() else {})
  if (target / model_folder.REFINE_JSON).is_file():
    logging.warning("%s: its %s (tuned for the weights replaced) is not kept; tune the new ones with "
                    "experiments.tune_refine", target, model_folder.REFINE_JSON)
  for folder in (target.parent, reports_dir.parent):
    folder.mkdir(parents=True, exist_ok=True)
  with atomic.atomic_directory(target) as staging:
    shutil.copytree(best, staging, dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns(*ORBAX_LEFTOVERS))
    # The reports are committed first (inner block), the model last: a failure before either
    # commit leaves both folders as they were.
    with atomic.atomic_directory(reports_dir, merge=True) as report_staging:
      for name in REPORT_FILES:
        if (train_dir / name).is_file():
          shutil.copy2(train_dir / name, report_staging / name)
      if results:
        formats.write_json(report_staging / RESULTS_JSON, results)
      for key in results.get("test") or {}:  # this evaluation's sets (not an earlier run's)
        if (workdir / TEST_DIR / key).is_dir():
          shutil.copytree(workdir / TEST_DIR / key, report_staging / TEST_DIR / key)
      link = Path(os.path.relpath(reports_dir, target)).as_posix()
      formats.write_text(staging / README, model_readme(
          target.name, formats.read_json(best / model_folder.MODEL_JSON), config, results, link))
  return ExportTargets(target, reports_dir)


def run_release(config: ml_collections.ConfigDict, workdir: str | Path, export_dir: str | Path,
                heightmaps_dir: str | Path | None = None, skip_train: bool = False, *,
                reports_dir: str | Path | None = None, overwrite: bool = False,
                overwrite_shipped: bool = False) -> dict[str, Any]:
  """Trains (unless skip_train), evaluates and exports the release model (module docstring).

  Args:
    config: a release config with config.dataset_dir set.
    workdir: run folder (train/, test/, tuned_<part>.json, test_results.json, EXPORTED).
    export_dir: the model folder to write (check_export: new, or an earlier export with overwrite).
    heightmaps_dir: a folder of real height maps, tested as full maps, or None.
    skip_train: evaluate and export the existing best model of <workdir>/train.
    reports_dir: the reports folder (None: default_reports_dir(export_dir)).
    overwrite, overwrite_shipped: see check_export.

  Returns:
    {"training": train results (None when skipped), "reports": key → report,
     "export": the model folder, "export_reports": the reports folder}.

  Raises:
    ExportError: an export folder that does not pass check_export, before any work.
    gdc_jax.files.locks.LockedError: another release holds `workdir`.
  """
  dataset_dir = datasets.require_dataset_dir(config, "experiments.release")
  workdir = Path(workdir).absolute()
  heightmaps = Path(heightmaps_dir) if heightmaps_dir else None
  checks = dict(overwrite=overwrite, overwrite_shipped=overwrite_shipped,
                keep=export_keep(config, heightmaps))
  check_export(workdir, export_dir, reports_dir, **checks)
  with locks.hold(workdir, "release"):
    train_dir = workdir / TRAIN_DIR
    training = None
    if not skip_train:
      training = train.train_and_evaluate(config, str(train_dir))
      logging.info("training: %s", training)
    by_set = evaluate_model(config, train_dir / model_folder.BEST_MODEL_DIR, dataset_dir, workdir,
                            heightmaps)
    targets = check_export(workdir, export_dir, reports_dir, **checks)  # again: hours later
    exported = export(train_dir, workdir, targets.model, targets.reports)
    formats.write_text(workdir / EXPORTED_MARKER, f"{exported.model}\n{exported.reports}\n")
  return {"training": training, "reports": by_set, "export": exported.model,
          "export_reports": exported.reports}
