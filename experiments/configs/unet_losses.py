"""The loss ablation on the multi-scale model (issue 26, item 5): about 70 minutes of a 2-core CPU.

Usage (reuse the UNet release data and its baselines: link runs/unet/tuned_*.json and
runs/unet/baseline_cache/ into the workdir first, as experiments/studies/ describes):
  python -m experiments.ablate_losses --config experiments/configs/unet_losses.py \
      --workdir runs/unet_losses --config.dataset_dir=runs/unet/data

The paper's four losses (Table 1) each train the UNet of experiments/configs/unet.py
(widths 16…128, 505-px receptive field) FROM SCRATCH on the same data, with the same
budget: 3200 steps of 2 × 128² patches (4× the 800 steps of the 2026-12-14 ablation and
4× its pixels, which were 8 × 64² per step; 128² is 4 × the stride 32), Adam lr 5e-4,
300 warm-up steps, cosine to 1 %, global-norm clip 1 (the UNet's recipe; lr 1e-3
saturated the bounded normal model's tanh from scratch in that ablation). No loss
warm-up: each row is its own loss from step 0. The height, Laplacian and gradient models
are unbounded and the normal model bounded, as in the paper; each adds the release's
0.05 × height term. Val picks each run's step; the tables are the TEST split and the full
real maps, against baselines tuned on val. Results:
experiments/studies/loss_ablation_2026_12_23.md.
"""

import ml_collections

from experiments.configs import ablation_release
from experiments.configs import unet


def get_config() -> ml_collections.ConfigDict:
  config = ablation_release.get_config()
  model = unet.get_config()
  for field in ("generate_mesh_extra", "architecture", "widths", "width", "depth", "lr",
                "warmup_steps", "schedule", "grad_clip", "eval_crop", "eval_max_images",
                "eval_batch", "log_every"):
    config[field] = model[field]
  config.release.test_sets = model.release.test_sets
  config.patch = 128  # 4 × the stride 32; the release trains 4 × 192²
  config.batch = 2    # 32 k pixels per step, as the 2026-12-14 ablation's 8 × 64²
  config.warmup_loss = ""
  config.warmup_loss_steps = 0
  config.steps = 3200
  config.eval_every = 400
  config.patience = 4
  return config
