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

Training, from scratch, sized for about two hours of the 2-core CPU (about
1.1 s per step of 4 × 192² patches alone, 0.13 Mpx/s):
  * patches of 192² (a wide receptive field needs context; 6 × the stride),
    batch 4;
  * the gradient loss (Eq. 7) + the height loss (Eq. 5) for the first 1000
    steps, then the paper's normal loss (Eq. 4) + 0.05 × the height loss,
    which pins the offset the normal loss cannot see;
  * Adam (0.9, 0.999, 1e-8), lr 5e-4, 300 warm-up steps, cosine to 1 % at
    step 3500, global-norm clip 1; validation every 250 steps on 256² centre
    crops of every val image; the best val PSNR is kept.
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
  config.warmup_loss_steps = 1000
  config.lr = 5e-4
  config.warmup_steps = 300
  config.schedule = "cosine"
  config.steps = 3500
  config.grad_clip = 1.0
  config.eval_every = 250
  config.eval_crop = 256
  config.eval_max_images = 0
  config.eval_batch = 4
  config.patience = 12
  config.log_every = 25
  config.release.compare_with = ("default",)  # the shipped GDCNet w32 d8 it must beat
  # BM3D takes minutes per 1024² image on this CPU; all 12 held-out 1024² images are scored.
  config.release.test_sets = (("meshes", "meshes", 0), ("meshes_512", "meshes_512", 0),
                              ("procedural", "procedural", 0), ("heights", "heights", 0),
                              ("meshes_1024", "meshes_1024", 0))
  return config
