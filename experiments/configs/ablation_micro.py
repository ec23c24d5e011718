"""A micro loss ablation for tests: width 8, depth 2, 2 steps on 32-48 px images.

The dataset (config.dataset_dir) and the out-of-domain folder
(config.ablation.ood_dir) are set by the caller; tests build both.
"""

import ml_collections

from experiments.configs import ablation_tiny


def get_config() -> ml_collections.ConfigDict:
  config = ablation_tiny.get_config()
  config.width = 8
  config.depth = 2
  config.patch = 32
  config.batch = 4
  config.steps = 2
  config.warmup_steps = 1
  config.eval_every = 2                # one validation: compiling dominates
  config.log_every = 1
  config.eval_crop = 32
  config.eval_max_images = 2
  config.eval_batch = 2
  config.data_threads = 1
  config.generate_scenes = 5            # scene 4 is val (data_gen: every fifth)
  config.generate_views = 1
  config.generate_resolution = 48
  config.generate_test_scenes = 1
  config.ablation.baselines = ("gaussian", "box")
  config.ablation.tune_crop = 32
  config.ablation.tune_max_images = 2
  config.ablation.test_crop = 40
  config.ablation.test_max_images = 2
  config.ablation.ood_dir = ""
  config.ablation.ood_crop = 32
  config.ablation.ood_max_images = 2
  config.ablation.closeups = 1
  config.ablation.closeup_px = 24
  return config
