"""Stage 2 of the shipped JPEG model: trained through the JPEG coefficient projection.

`gdc restore` projects the JPEG model's output onto the quantization cells of
the file's DCT coefficients (gdc_jax.core.jpeg.project_coefficients). Stage 1
(experiments/configs/jpeg.py) trained the network without it; this stage
fine-tunes it with the loss taken after the projection
(config.jpeg_projection: each patch carries its table, gdc_jax.training.train.train_step
projects with gdc_jax.core.jpeg.project_coefficients_jax), so the network learns
what the projection cannot fix, on the release data.

  python -m experiments.train --config experiments/configs/jpeg_projected.py \
      --workdir runs/jpeg2 --config.dataset_dir=runs/release/data \
      --config.init_from=<stage-1 weights: gdc_jax/weights/jpeg of commit 9f3183d>

Validation during training is on 8-bit rounded inputs (gdc_jax.training.data.eval_set),
so the run goes all its steps and the last step is exported
(gdc_jax/weights/jpeg/README.md has the numbers).
"""

import ml_collections

from experiments.configs import jpeg


def get_config() -> ml_collections.ConfigDict:
  config = jpeg.get_config()  # the stage-1 network, bound, qualities, patch, batch and lr
  config.jpeg_projection = True
  config.dataset_dir = ""  # the release data: --config.dataset_dir=runs/release/data
  config.init_from = ""  # the stage-1 weights: --config.init_from=DIR
  config.steps = 2000
  config.eval_every = 500
  return config
