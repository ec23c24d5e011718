"""The loss ablation (the paper's Tables 1–2): a thin main over experiments.recipes.ablation.run_ablation.

  python -m experiments.ablate_losses --config experiments/configs/ablation_tiny.py \
      --workdir runs/ablation_tiny

Makes the dataset with data_gen in <workdir>/dataset when config.dataset_dir
is empty, then trains GDCNet with the height, Laplacian, gradient (unbounded,
as in the paper) and normal (bounded) losses under one config, evaluates each
with the tuned baselines on the in-domain test split and on
../shared/data/heightmaps when present (config.ablation.ood_dir = 'auto'),
and writes <workdir>/report.md, ablation.csv, training.csv and the figures.
Rerunning with the same --workdir resumes the trainings and reuses the
dataset and the tuned baseline parameters.
"""

from pathlib import Path

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from data_gen import ensure
from experiments.recipes import ablation
from gdc_jax import errors
from gdc_jax.training import train

REPO = Path(__file__).resolve().parents[1]
# What config.ablation.ood_dir = 'auto' means: the project's real height maps, when present.
DEFAULT_OOD_DIR = REPO.parent / "shared" / "data" / "heightmaps"

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for the runs, tables and figures.")
_CONFIG = config_flags.DEFINE_config_file(
    "config", str(REPO / "experiments" / "configs" / "ablation_tiny.py"),
    "Ablation configuration file (default: the repository's ablation_tiny.py, wherever "
    "the command runs from).",
    lock_config=True)
flags.mark_flags_as_required(["workdir"])


def resolve_ood_dir(setting: str, default: Path = DEFAULT_OOD_DIR) -> str:
  """config.ablation.ood_dir with 'auto' replaced by `default` if it is a folder, else ''."""
  if setting == ablation.OOD_AUTO:
    return str(default) if default.is_dir() else ""
  return setting


def run(config, workdir: str | Path) -> dict:
  """Makes the dataset if needed (data_gen), resolves ood_dir, runs the ablation."""
  workdir = Path(workdir).absolute()
  train.check_config(config)
  dataset_dir = ensure.ensure_dataset(config, workdir / "dataset")
  config = config.copy_and_resolve_references()
  config.dataset_dir = str(dataset_dir)
  config.ablation.ood_dir = resolve_ood_dir(config.ablation.ood_dir)
  return ablation.run_ablation(config, workdir)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  results = run(_CONFIG.value, _WORKDIR.value)
  logging.info("Ablation done in %.1f min; report: %s", results["seconds"] / 60,
               results["report"])
  print(results["report_text"])


if __name__ == "__main__":
  errors.run(main, "experiments.ablate_losses")
