"""The multi-scale release candidate (issue 26): a U-Net behind the one restore pipeline.

Recipe (one command, resumable: rerun it to continue after a stop):
  python -m experiments.release --config experiments/configs/unet.py --workdir runs/unet \
      --export runs/unet/export

Data: the release data (experiments/configs/release.py) with more held-out
scenes at the paper's size: reliefs of the training meshes at 256² (100
scenes × 2 views), 512² (24 × 2) and 1024² (12 × 2); procedural shapes at
256²; 96 procedural height maps; held-out meshes only in test: 16 images at
256², 12 at 512², 12 at 1024².

Model (gdc_jax.core.models.UNet): widths 16, 32, 48, 64, 96, 128 (5
down-samplings, stride 32), one EDSR block per level and side: about 31 k
multiply–adds per pixel (1/5.1 of GDCNet w32 d8), a 505-px receptive field.

Training, from scratch, in one working stretch: 75 min wall on the 2-core CPU
(2026-12-22, 1.8–2.0 steps of 4 × 192² patches per second, about 0.27 Mpx/s;
best val at step 5750; experiments/reports/unet/README.md has the curve and test tables):
  * patches of 192² (a wide receptive field needs context; 6 × the stride),
    batch 4;
  * the gradient loss (Eq. 7) + the height loss (Eq. 5) for the first 6000
    steps, then the paper's normal loss (Eq. 4) + 0.05 × the height loss for
    the last 2000 (low-lr) steps, which pins the offset the normal loss cannot
    see; the best val PSNR is kept;
  * Adam (0.9, 0.999, 1e-8), lr 5e-4, 300 warm-up steps, cosine to 1 % at
    step 8000, global-norm clip 1; validation every 250 steps on 256² centre
    crops of every val image.
  The first run of this model (2026-12-18, experiments/reports/unet/README.md)
  switched to the normal loss at step 1000: val PSNR had risen 1.1 dB per 250
  steps under the gradient loss and went flat (+0.3 dB in 1500 steps) from
  the switch on, at 90–40 % of the peak lr. This run keeps the gradient
  loss for most of the schedule.
  (lr 1e-3 with the gradient loss saturated tanh on every pixel by step
  250, before the UNet's residual and skip scales existed.)
"""

from experiments.configs import release


def get_config():
  config = release.get_config()
  config.generate_mesh_extra = ((512, 24, 6), (1024, 12, 6))  # (side, scenes, test scenes)
  config.architecture = "unet"
  config.widths = (16, 32, 48, 64, 96, 128)
  config.width = 16
  config.depth = 1
  config.patch = 192
  config.batch = 4
  config.loss = "normal"
  config.height_weight = 0.05
  config.warmup_loss = "gradient+height"
  config.warmup_loss_steps = 6000
  config.lr = 5e-4
  config.warmup_steps = 300
  config.schedule = "cosine"
  config.steps = 8000
  config.grad_clip = 1.0
  config.eval_every = 250
  config.eval_crop = 256
  config.eval_max_images = 0
  config.eval_batch = 4
  config.patience = 12
  config.log_every = 25
  config.release.compare_with = ("default",)  # the shipped GDCNet w32 d8 it must beat
  # Every test image of each release set, the 12 held-out 1024² ones included (the release
  # scores 4 there: BM3D takes minutes per 1024² image on this CPU).
  config.release.test_sets = tuple((key, part, 0) for key, part, _ in config.release.test_sets)
  return config
