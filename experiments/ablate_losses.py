"""The loss ablation (the paper's Tables 1–2): a thin main over gdc_jax.ablation.run_ablation.

  python -m experiments.ablate_losses --config experiments/configs/ablation_tiny.py \
      --workdir runs/ablation_tiny

Trains GDCNet with the height, Laplacian, gradient (unbounded, as in the paper)
and normal (bounded) losses under one config, evaluates each with the tuned
baselines on the in-domain test split and on ../shared/data/heightmaps when
present, and writes <workdir>/report.md, ablation.csv, training.csv and the
figures. Rerunning with the same --workdir resumes the trainings and reuses
the dataset and the tuned baseline parameters.
"""

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from gdc_jax import ablation

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for the runs, tables and figures.")
_CONFIG = config_flags.DEFINE_config_file(
    "config", "experiments/configs/ablation_tiny.py", "Ablation configuration file.",
    lock_config=True)
flags.mark_flags_as_required(["workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  results = ablation.run_ablation(_CONFIG.value, _WORKDIR.value)
  logging.info("Ablation done in %.1f min; report: %s", results["seconds"] / 60,
               results["report"])
  print(results["report_text"])


if __name__ == "__main__":
  app.run(main)
