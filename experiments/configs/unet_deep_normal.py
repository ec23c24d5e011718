"""Stage 2 of the deeper UNet (issue 26): the paper's normal loss from its best gradient-loss model.

Recipe (resumable):
  python -m experiments.train --config experiments/configs/unet_deep_normal.py \
      --workdir runs/unet_deep_normal/train --config.dataset_dir=runs/unet/data

Stage 1 (experiments/configs/unet_deep.py) chose its step 3500, a
gradient + height-loss step: on the test split it led the shipped GDCNet in
PSNR on every set (+0.06 to +0.46 dB) but trailed it in the capped mean
normal error on four of six (its 1500 normal-loss steps ran at the cosine's
tail and lowered the val capped mean 5.12 → 5.01° while PSNR fell 0.2 dB).

This stage starts from that model (experiments/reports/unet_deep/best_model)
and trains with the normal loss (Eq. 4) + 0.2 × the height loss (Eq. 5; four
times stage 1's weight, to hold PSNR while the normals improve) for 2500
steps, Adam lr 1.5e-4, 100 warm-up steps, cosine; the best val capped mean
is kept (val PSNR would keep the start).

Run 2026-12-22: stopped at step 1250 (16 min): the val capped mean went
5.12 → 4.98–5.04° and stayed there, PSNR 64.6–65.0 dB, against the shipped
default's 4.72° on the same crops (experiments/reports/unet_deep/README.md).
"""

from experiments.configs import unet_deep


def get_config():
  config = unet_deep.get_config()
  config.init_from = "experiments/reports/unet_deep/best_model"
  config.init_grow = False
  config.warmup_loss = ""
  config.warmup_loss_steps = 0
  config.loss = "normal"
  config.height_weight = 0.2
  config.lr = 1.5e-4
  config.warmup_steps = 100
  config.steps = 2500
  config.early_stopping_metric = "capped_mean_deg"
  return config
