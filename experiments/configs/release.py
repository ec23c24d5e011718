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
  config.generate_scenes = 60
  config.generate_views = 2
  config.generate_resolution = 256
  config.generate_test_scenes = 5
  config.generate_mesh_dir = "../shared/data/meshes"  # from the repository root; skipped if absent
  config.width = 32
  config.depth = 8
  config.patch = 64
  config.batch = 8
  config.loss = "normal"
  config.height_weight = 0.05
  config.lr = 1e-3
  config.warmup_steps = 100
  config.schedule = "cosine"
  config.steps = 4000
  config.eval_every = 250
  config.eval_crop = 128
  config.eval_max_images = 16
  config.eval_batch = 8
  config.early_stopping_metric = "psnr_db"
  config.patience = 8
  config.log_every = 20
  config.data_threads = 2

  # Evaluation of the best model (experiments.release.evaluate_model).
  config.release = ml_collections.ConfigDict()
  config.release.baselines = ("gaussian", "bilateral", "tv", "nlm", "wavelet", "guided", "bm3d",
                              "box", "box_thin_plate")
  config.release.tune_metric = "psnr"
  config.release.tune_crop = 128       # val crops centred on the relief that tune the baselines
  config.release.tune_max_images = 8
  config.release.test_crop = 256       # in-domain: val crops centred on the relief
  config.release.test_max_images = 24
  config.release.ood_crop = 256        # out-of-domain: top-left crops of the height-map folder
  config.release.ood_max_images = 0    # 0: all
  return config
