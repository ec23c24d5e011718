"""A CPU smoke run of a few minutes: a small GDCNet on a small procedural dataset.

Usage:
  python -m experiments.train --config experiments/configs/tiny.py --workdir runs/tiny
"""

from experiments.configs import default


def get_config():
  config = default.get_config()
  config.generate_scenes = 12
  config.generate_resolution = 128
  config.width = 16
  config.depth = 4
  config.patch = 48
  config.batch = 8
  config.lr = 1e-3
  config.warmup_steps = 50
  config.steps = 1500
  config.eval_every = 100
  config.eval_crop = 96
  config.eval_max_images = 8
  config.eval_batch = 8
  config.patience = 5
  config.log_every = 20
  config.data_threads = 2
  return config
