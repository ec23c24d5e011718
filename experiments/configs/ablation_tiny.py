"""The loss ablation on a CPU in minutes: tiny.py's model, four losses, baselines.

Measured: about 5 minutes on an idle 2-core CPU without ../shared, 16 on a loaded one
with it.

Usage:
  python -m experiments.ablate_losses --config experiments/configs/ablation_tiny.py \
      --workdir runs/ablation_tiny
  (bound all four losses: --config.bound_all=True; another dataset: --config.dataset_dir=PATH)

Training is shorter than tiny.py's (500 steps at most per loss) so that four
runs, the dataset, the baseline tuning and both evaluations fit the budget
on 2 CPU cores; the numbers show the pipeline, not the paper's accuracy.
"""

import ml_collections

from experiments.configs import tiny


def get_config() -> ml_collections.ConfigDict:
  config = tiny.get_config()
  config.losses = ("height", "laplacian", "gradient", "normal")
  config.bound_all = False             # True: tanh-bound every loss (the paper bounds only normal)

  # The procedural dataset made with data_gen when dataset_dir is empty:
  # 12 scenes (80/20 train/val) × 2 views at 128², plus 2 held-out test scenes.
  config.generate_scenes = 12
  config.generate_views = 2
  config.generate_resolution = 128
  config.generate_test_scenes = 2
  config.generate_workers = 1

  config.steps = 500
  config.warmup_steps = 50
  config.eval_every = 100
  config.eval_crop = 0                 # whole 128² val images
  config.eval_max_images = 4
  config.eval_batch = 4
  config.patience = 3
  config.progress_bar = False

  config.ablation = ml_collections.ConfigDict()
  config.ablation.release_test_sets = False  # True: the release's test sets (ablation_release.py)
  config.ablation.baselines = ("tv", "nlm", "bm3d", "box")
  config.ablation.tune_metric = "psnr"  # a key of gdc_jax.evaluation.baselines.METRICS
  config.ablation.tune_crop = 0        # val images used whole for tuning
  config.ablation.tune_max_images = 4
  config.ablation.test_split = "test"  # in-domain; falls back to 'val' if the dataset has none
  config.ablation.test_crop = 0
  config.ablation.test_max_images = 8
  config.ablation.ood_dir = "auto"     # main: <repo>/../shared/data/heightmaps if present
  config.ablation.ood_crop = 256       # top-left crops, as in METHOD.md's table
  config.ablation.ood_max_images = 8
  config.ablation.closeups = 3
  config.ablation.closeup_px = 64
  config.ablation.tile = 0             # inference tile (0: gdc_jax.restoration.inference default)
  return config
