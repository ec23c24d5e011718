r"""Makes the data, then trains, measures and exports the release model (gdc_jax/weights/default).

  python -m experiments.release --config experiments/configs/release.py --workdir runs/release

A thin main over experiments.recipes.release.run_release. Steps, each resumable (a rerun
skips what is finished):
  1. data (data_gen/ensure.py): <workdir>/data/procedural and, when
     config.generate_mesh_dir (relative to the repository root) exists,
     <workdir>/data/meshes, combined under <workdir>/data/manifest.json;
  2. training: gdc_jax.training.train.train_and_evaluate(config, <workdir>/train);
  3. evaluation of the best model on the test split (never val) against the
     8-bit input, the model it was fine-tuned from and the baselines tuned on
     the val split: each part of config.release.test_sets (held-out meshes at
     256², 512², 1024²; procedural shapes; procedural height maps) and the
     full maps of --heightmaps, in <workdir>/test/<set>;
  4. export: the model folder (model.json, params/, a README.md with the test
     tables) to --export, and the run's config.json, metrics.jsonl,
     results.json and test reports to --reports (default:
     experiments/reports/<name> for gdc_jax/weights/<name>, else
     <export>_reports beside the export).

Before any data is made, the export folders are checked
(experiments.recipes.release.check_export): each must be a new folder, or an
earlier export with --overwrite (a model folder, recognised by its
model.json, holding only a model's files; a reports folder, by its
results.json or metrics.jsonl); the shipped weights gdc_jax/weights/<name>
(the default --export) only with --overwrite_shipped; never the workdir, a
folder above it or a folder the run reads (<workdir>/export is fine). A
second release on the same workdir is refused while the first runs.
"""

from pathlib import Path

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from data_gen import ensure
from gdc_jax import errors
from gdc_jax.evaluation import reports
from gdc_jax.files import locks
from experiments.recipes import release
from gdc_jax.training import train

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EXPORT = REPO / "gdc_jax" / "weights" / "default"
DEFAULT_HEIGHTMAPS = REPO.parent / "shared" / "data" / "heightmaps"

with errors.flag_errors("experiments.release"):  # --config.x overrides apply as the flag is made
  _CONFIG = config_flags.DEFINE_config_file("config", str(REPO / "experiments/configs/release.py"),
                                            "Release config.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/release", "Run directory.")
_EXPORT = flags.DEFINE_string(
    "export", str(DEFAULT_EXPORT), "The model folder to write: a new folder, or an earlier export "
    "with --overwrite (gdc_jax/weights/<name>, the shipped weights: with --overwrite_shipped).")
_REPORTS = flags.DEFINE_string(
    "reports", "", "The folder for the run's config, training log, results and test reports "
    "(default: experiments/reports/<name> for gdc_jax/weights/<name>, else <export>_reports).")
_OVERWRITE = flags.DEFINE_bool(
    "overwrite", False, "Replace the model folder at --export and the reports at --reports of an "
    "earlier export (the model folder as a whole; in the reports folder only what the export "
    "writes).")
_OVERWRITE_SHIPPED = flags.DEFINE_bool(
    "overwrite_shipped", False, "Replace the shipped weights gdc_jax/weights/<name> (README "
    "included: a new one is written) and their reports in experiments/reports/<name>.")
_HEIGHTMAPS = flags.DEFINE_string("heightmaps", str(DEFAULT_HEIGHTMAPS),
                                  "Real height maps, tested as full maps (if present).")
_SKIP_TRAIN = flags.DEFINE_bool("skip_train", False, "Evaluate and export the existing best model.")
_BASELINES_ONLY = flags.DEFINE_bool(
    "baselines_only", False, "Only make the data, tune the baselines on val and score them on "
    "the test sets (cached in <workdir>/baseline_cache for the real run; reports in "
    "<workdir>/test_baselines_only), e.g. while the model trains elsewhere.")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = _CONFIG.value.copy_and_resolve_references()
  workdir = Path(_WORKDIR.value).absolute()
  train.check_config(config)
  if config.generate_mesh_dir:
    config.generate_mesh_dir = str((REPO / config.generate_mesh_dir).resolve())
  heightmaps = Path(_HEIGHTMAPS.value)
  if not heightmaps.is_dir():
    logging.warning("%s not found: no out-of-domain evaluation", heightmaps)
  heightmaps = heightmaps if heightmaps.is_dir() else None
  export = dict(reports_dir=_REPORTS.value or None, overwrite=_OVERWRITE.value,
                overwrite_shipped=_OVERWRITE_SHIPPED.value)
  release.check_export(workdir, _EXPORT.value, keep=release.export_keep(config, heightmaps),
                       **export)  # before any data is made (run_release checks again)
  with locks.hold(workdir, "release"):
    config.dataset_dir = str(ensure.ensure_dataset(config, workdir / release.DATA_DIR))
    if _BASELINES_ONLY.value:
      by_set = release.evaluate_model(config, None, Path(config.dataset_dir), workdir, heightmaps)
      for key, report in by_set.items():
        print(f"\n## {key}\n\n{reports.summary_markdown(report['summary'])}")
      return
    results = release.run_release(config, workdir, _EXPORT.value, heightmaps,
                                  skip_train=_SKIP_TRAIN.value, **export)
  for key, report in results["reports"].items():
    print(f"\n## {key}\n\n{reports.summary_markdown(report['summary'])}")
  print(f"exported the release model to {results['export']} and its reports to "
        f"{results['export_reports']}")


if __name__ == "__main__":
  errors.run(main, "experiments.release")
