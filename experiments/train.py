"""Trains GDCNet: a thin main over gdc_jax.train.train_and_evaluate.

  python -m experiments.train --config experiments/configs/tiny.py --workdir runs/tiny
  python -m experiments.train --config experiments/configs/default.py --workdir runs/default \
      --config.dataset_dir=/data/gdc --config.lr=2e-4

Rerunning with the same --workdir resumes from its latest checkpoint.
"""

from absl import app
from absl import flags
from absl import logging
import jax
from ml_collections import config_flags

from gdc_jax import train

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and the model.")
_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Training configuration file (experiments/configs/*.py).", lock_config=True)
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = _CONFIG.value
  if config.distributed:
    jax.distributed.initialize()
  logging.info("JAX process %d of %d, devices: %s", jax.process_index(), jax.process_count(),
               jax.devices())
  results = train.train_and_evaluate(config, _WORKDIR.value)
  best = results["best"] or {}
  logging.info("Done at step %d (best step %s): val PSNR %.3f dB, capped mean normal error %.3f°",
               results["step"], results["best_step"], best.get("psnr_db", float("nan")),
               best.get("capped_mean_deg", float("nan")))


if __name__ == "__main__":
  app.run(main)
