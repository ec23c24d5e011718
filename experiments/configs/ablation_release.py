"""The loss ablation at the release recipe's data and architecture: about 1 hour of a 2-core CPU.

Usage (reuse the release data if it was made: --config.dataset_dir=runs/release/data):
  python -m experiments.ablate_losses --config experiments/configs/ablation_release.py \
      --workdir runs/ablation_release

The four losses of the paper's Table 1 each train GDCNet w32 d8 (the release
architecture, 39 px receptive field) on the release data (reliefs of the
training meshes at 256², 512², 1024², procedural shapes and procedural
height maps; data_gen/ensure.py from the generate_* fields of
experiments/configs/release.py), FROM SCRATCH: fine-tuning every loss from
the release weights would favour the loss those weights were trained with
(normal). Each run gets the same budget, 800 steps (about 15 minutes at
~1 s per step on an idle 2-core CPU; about 1 h for the four), lr 1e-3
with a short warm-up and a cosine decay; the height and Laplacian/gradient losses are unbounded and the
normal loss bounded, as in the paper (bound_all flips that). Validation picks
each run's step; the tables are on the TEST split (held-out meshes) and on
the full real height maps, against baselines tuned on val.
"""

import ml_collections

from experiments.configs import release


def get_config() -> ml_collections.ConfigDict:
  config = release.get_config()
  config.losses = ("height", "laplacian", "gradient", "normal")
  config.bound_all = False
  config.init_from = ""                # from scratch: no loss is favoured by the init
  config.height_weight = 0.05          # the release's offset pin (0: the paper's pure losses)
  config.lr = 1e-3
  config.warmup_steps = 50
  config.steps = 800
  config.eval_every = 200
  config.patience = 4
  config.progress_bar = True

  config.ablation = ml_collections.ConfigDict()
  # The release's test sets, one per part, baselines tuned per part (config.release); run with
  # --workdir beside a release workdir's tuned_*.json and baseline_cache/ to reuse them.
  config.ablation.release_test_sets = True
  config.ablation.baselines = ("nlm", "bm3d", "box")
  config.ablation.tune_metric = "psnr"
  config.ablation.tune_crop = 128
  config.ablation.tune_max_images = 8
  config.ablation.test_split = "test"  # held-out meshes, procedural and height-map test scenes
  config.ablation.test_crop = 0        # whole images
  config.ablation.test_max_images = 0
  config.ablation.ood_dir = "auto"     # <repo>/../shared/data/heightmaps if present
  config.ablation.ood_crop = 0         # full maps
  config.ablation.ood_max_images = 0
  config.ablation.closeups = 3
  config.ablation.closeup_px = 96
  config.ablation.tile = 0
  return config
