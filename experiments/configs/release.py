"""The release model shipped in gdc_jax/weights/default: a CPU-sized GDCNet.

Recipe (one command, resumable: rerun it to continue after a stop):
  python -m experiments.release --config experiments/configs/release.py --workdir runs/release

Data: two data_gen datasets at 256² made inside <workdir>/data and combined
under one manifest, 60 scenes × 2 views each: built-in procedural shapes and
the real meshes of ../shared/data/meshes (when present). Splits by scene
(80/20 train/val) plus held-out test scenes.

Model and training, chosen to fit about two hours of a 2-core CPU:
  * width 32, depth 8 (receptive field 39 × 39), patch 64, batch 8: about
    1 s per step on an idle 2-core CPU;
  * loss: the paper's normal loss (Eq. 4) plus 0.05 × the height loss (Eq. 5).
    The pure normal loss is blind to a constant offset of Φ and drifts into
    tanh saturation (measured: PSNR below the 8-bit input after 1500 steps of
    the tiny config); the height term pins the offset;
  * Adam (0.9, 0.999, 1e-8), lr 1e-3, 100 warm-up steps, cosine decay over
    4000 steps; validation every 250 steps on 16 crops of 128², early stopping
    on validation PSNR with patience 8.
"""

import ml_collections

from experiments.configs import default


def get_config():
  config = default.get_config()
  config.dataset_dir = ""  # experiments.release makes <workdir>/data (data_gen/ensure.py)
  config.generate_scenes = 100
  config.generate_views = 2
  config.generate_resolution = 256
  config.generate_test_scenes = 8
  config.generate_mesh_dir = "../shared/data/meshes"  # from the repository root; skipped if absent
  config.generate_mesh_extra = ((512, 24, 6), (1024, 4, 4))  # (side, scenes, test scenes)
  config.generate_height_maps = 96
  config.generate_height_resolution = 256
  config.generate_workers = 2
  config.width = 32
  config.depth = 8
  config.patch = 64
  config.batch = 8
  config.loss = "normal"
  config.height_weight = 0.05
  config.lr = 1e-4
  config.warmup_steps = 100
  config.schedule = "cosine"
  config.steps = 3000
  config.eval_every = 250
  config.eval_crop = 128
  config.eval_max_images = 0          # all val images (every part), 128² centre crops
  config.eval_batch = 8
  config.early_stopping_metric = "psnr_db"
  config.patience = 8
  config.log_every = 20
  config.data_threads = 2
  # Slopes up to 3× steeper than the renders (lowered per patch to stay in 0..255):
  # fine detail on steep relief, where the 8-bit input is already good, must be
  # left alone (the previous weights, trained at 0.5–1×, hurt it: issue 13 notes).
  config.height_scale_max = 3.0

  # Evaluation of the best model on the test split (experiments.recipes.release.evaluate_model).
  config.release = ml_collections.ConfigDict()
  config.release.baselines = ("gaussian", "nlm", "bm3d", "box")
  config.release.tune_metric = "psnr"
  config.release.tune_crop = 128       # val crops centred on the relief that tune the baselines
  config.release.tune_max_images = 8
  # (test part, part whose val split tunes the baselines, most images; 0: all): held-out
  # meshes at three sides, procedural shapes, procedural height maps; whole test images.
  # Each side tunes on its own val renders (BM3D's σ tuned at 256² gave 15° at 1024²).
  # BM3D takes minutes per 1024² image on this CPU: 4 of them (2 scenes × 2 views).
  config.release.test_sets = (("meshes", "meshes", 0), ("meshes_512", "meshes_512", 0),
                              ("procedural", "procedural", 0), ("heights", "heights", 0),
                              ("meshes_1024", "meshes_1024", 4))
  config.release.heightmaps_tuning = "heights"  # tunes the baselines for the real maps (all, whole)
  config.release.ensemble = True       # also measure the 8-fold self-ensemble
  config.release.compare_with = ()     # shipped names or model folders measured beside it
  return config
