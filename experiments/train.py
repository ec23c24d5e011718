"""Trains GDCNet: a thin main over gdc_jax.training.train.train_and_evaluate.

  python -m experiments.train --config experiments/configs/tiny.py --workdir runs/tiny
  python -m experiments.train --config experiments/configs/default.py --workdir runs/default \
      --config.dataset_dir=/data/gdc --config.lr=2e-4

With an empty config.dataset_dir, a procedural dataset is made once with
data_gen in <workdir>/dataset (data_gen/ensure.py). Rerunning with the same
--workdir resumes from its latest checkpoint. The config is checked before
any data is made or any file of the workdir changes; errors are one line
(--debug or GDC_DEBUG=1 for the traceback). Prints a progress bar and one
line per validation (--verbosity=0 for INFO logs of orbax and jax too).
"""

from pathlib import Path

from absl import app
from absl import flags
from absl import logging
import jax
from ml_collections import config_flags

from data_gen import ensure
from gdc_jax import errors
from gdc_jax.training import train

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and the model.")
_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Training configuration file (experiments/configs/*.py).", lock_config=True)
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = _CONFIG.value.copy_and_resolve_references()
  train.check_config(config)  # before any device, data or file is touched
  if config.distributed:
    jax.distributed.initialize()
    logging.info("JAX process %d of %d, devices: %s", jax.process_index(), jax.process_count(),
                 jax.devices())
  config.dataset_dir = str(ensure.ensure_dataset(config, Path(_WORKDIR.value) / "dataset"))
  results = train.train_and_evaluate(config, _WORKDIR.value)
  best = results["best"] or {}
  print(f"Done at step {results['step']} (best step {results['best_step']}): val PSNR "
        f"{best.get('psnr_db', float('nan')):.3f} dB, capped mean normal error "
        f"{best.get('capped_mean_deg', float('nan')):.3f}°; model in {results['best_model']}")


if __name__ == "__main__":
  errors.run(main, "experiments.train")
