"""The JPEG model shipped in gdc_jax/weights/jpeg: the release GDCNet fine-tuned on JPEG'd inputs.

Same network as gdc_jax/weights/default (w32 d8 GDCNet, normal loss + 0.05 ×
height loss), with a residual bound c = gdc_jax.core.jpeg.JPEG_RESIDUAL_BOUND
instead of 0.5 (the consistency clip does not hold for JPEG; why c: there),
fine-tuned on 8-bit patches encoded as JPEG on the fly at quality
q ~ U{60..98} (gdc_jax.training.data.make_patch, Pillow).

Recipe (from the repository root):
  1. the starting point, the shipped weights with the wider bound
     (gdc_jax.core.models.rebound_params: output layer scaled by 0.5 / c):
       python -m experiments.configs.jpeg runs/jpeg_init
  2. nice -n 5 python -m experiments.train --config experiments/configs/jpeg.py \
       --workdir runs/jpeg --config.init_from=runs/jpeg_init
  3. export the last step (validation during training is on 8-bit rounded
     inputs, gdc_jax.training.data.eval_set, so it does not select a JPEG model):
       see gdc_jax/weights/jpeg/README.md.
"""

import sys

import ml_collections

from experiments.configs import release

# Stage 1 trained on the data of experiments/studies/candidates_2026_12_14.md ("Data": 256²
# meshes + procedural + height maps in one manifest), made by that study's make_data.py, which
# is not in the repository. A mesh-only stand-in: python -m data_gen.make_dataset
# --out runs/candidates/data --mesh_dir ../shared/data/meshes --num_scenes 40 --test_scenes 6
# --seed 13; or the release data, as stage 2 used: --config.dataset_dir=runs/release/data
# (made by python -m experiments.release).
DATASET = "runs/candidates/data"


def get_config() -> ml_collections.ConfigDict:
  from gdc_jax.core import jpeg  # pylint: disable=g-import-not-at-top  (no JAX import)

  config = release.get_config()  # the shipped default's network, loss, patch, batch and lr
  config.dataset_dir = DATASET
  config.height_scale_max = 1.0  # as trained (the release recipe may widen it)
  config.residual_bound = jpeg.JPEG_RESIDUAL_BOUND
  config.saturation_threshold = 0.98 * config.residual_bound
  config.jpeg_quality_min = jpeg.QUALITY_MIN
  config.jpeg_quality_max = jpeg.QUALITY_MAX
  config.init_from = "runs/jpeg_init"
  config.warmup_steps = 50
  config.steps = 1600
  config.eval_every = 400
  config.eval_max_images = 16
  config.patience = 1000  # validation is on rounded 8-bit inputs: it must not stop a JPEG run
  return config


def make_init(target: str) -> None:
  """Step 1 of the recipe: the shipped default weights with the JPEG bound, in `target`."""
  import dataclasses  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import jpeg, models  # pylint: disable=g-import-not-at-top
  from gdc_jax.restoration import checkpoint  # pylint: disable=g-import-not-at-top
  from gdc_jax.restoration import registry  # pylint: disable=g-import-not-at-top

  params, config, metadata = checkpoint.read_model(registry.model_dir("default"))
  bound = jpeg.JPEG_RESIDUAL_BOUND
  checkpoint.save_model(target, models.rebound_params(params, config.residual_bound, bound),
                        dataclasses.replace(config, residual_bound=bound),
                        {"from": "default", "rebound": [config.residual_bound, bound],
                         "default_metadata": metadata})


if __name__ == "__main__":
  make_init(sys.argv[1])
