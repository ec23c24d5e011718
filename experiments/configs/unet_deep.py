"""The UNet with more decoder blocks, grown from the committed UNet (issue 26, third run).

Recipe (resumable: rerun it to continue after a stop):
  python -m experiments.train --config experiments/configs/unet_deep.py \
      --workdir runs/unet_deep/train --config.dataset_dir=runs/unet/data
  (the data of experiments/configs/unet.py; the release command of that config
  with this one makes the data, the baselines and the test tables)

Model: the widths of experiments/configs/unet.py with decoder depths
(2, 1, 2, 2, 1): a second EDSR block in the decoder at full resolution and at
levels 2 and 3, where the first two runs' lit close-ups kept a fine stripe
texture on gentle slopes and PSNR went flat (capacity at full resolution,
2 blocks × 16 channels). 39,224 multiply–adds per pixel (1/4.01 of GDCNet
w32 d8, benchmarks/flops.py), a 557-px receptive field.

Start: the committed UNet (experiments/reports/unet/best_model, step 5750 of
the gradient + height loss), grown (config.init_grow: its params copied, the
new blocks start as identity), so the run begins at that model's 64.70 dB val
instead of relearning it.

Data: parts equally likely (config.sample_by = 'part'): the 20 training
images at 1024² and 40 at 512² gave 4 % and 9 % of the patches (the image
count), and the test sets where BM3D leads are those sizes; now each of the
five parts gives 20 %.

Schedule: the gradient + height loss to step 4500, then the paper's normal
loss + 0.05 × the height loss to 6000; Adam lr 3e-4 (a fine-tuning start),
200 warm-up steps, cosine to 1 %; the best val PSNR is kept.
"""

from experiments.configs import unet


def get_config():
  config = unet.get_config()
  config.decoder_depths = (2, 1, 2, 2, 1)
  config.init_from = "experiments/reports/unet/best_model"
  config.init_grow = True
  config.sample_by = "part"
  config.warmup_loss_steps = 4500
  config.steps = 6000
  config.lr = 3e-4
  config.warmup_steps = 200
  return config
