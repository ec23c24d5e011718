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
  4. export (--export, default gdc_jax/weights/default): the model directory
     plus config.json, metrics.jsonl, results.json and the test reports.
"""

from pathlib import Path

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from data_gen import ensure
from gdc_jax import errors
from gdc_jax.evaluation import reports
from experiments.recipes import release
from gdc_jax.training import train

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EXPORT = REPO / "gdc_jax" / "weights" / "default"
DEFAULT_HEIGHTMAPS = REPO.parent / "shared" / "data" / "heightmaps"

_CONFIG = config_flags.DEFINE_config_file("config", str(REPO / "experiments/configs/release.py"),
                                          "Release config.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/release", "Run directory.")
_EXPORT = flags.DEFINE_string("export", str(DEFAULT_EXPORT), "Where to put the shipped model.")
_HEIGHTMAPS = flags.DEFINE_string("heightmaps", str(DEFAULT_HEIGHTMAPS),
                                  "Real height maps, tested as full maps (if present).")
_SKIP_TRAIN = flags.DEFINE_bool("skip_train", False, "Evaluate and export the existing best model.")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = _CONFIG.value.copy_and_resolve_references()
  workdir = Path(_WORKDIR.value).absolute()
  train.check_config(config)
  if config.generate_mesh_dir:
    config.generate_mesh_dir = str((REPO / config.generate_mesh_dir).resolve())
  config.dataset_dir = str(ensure.ensure_dataset(config, workdir / "data"))
  heightmaps = Path(_HEIGHTMAPS.value)
  if not heightmaps.is_dir():
    logging.warning("%s not found: no out-of-domain evaluation", heightmaps)
  results = release.run_release(config, workdir, _EXPORT.value,
                                heightmaps if heightmaps.is_dir() else None,
                                skip_train=_SKIP_TRAIN.value)
  for key, report in results["reports"].items():
    print(f"\n## {key}\n\n{reports.summary_markdown(report['summary'])}")
  print(f"exported the release model to {_EXPORT.value}")


if __name__ == "__main__":
  errors.run(main, "experiments.release")
