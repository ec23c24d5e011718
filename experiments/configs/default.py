"""The paper's setup: GDCNet with d = 16 blocks, width 64, normal loss, bounded output.

The paper gives the optimizer (Adam, β1 = 0.9, β2 = 0.999, ε = 1e-8) and early
stopping on the validation set, but not the patch size, batch size, learning
rate or length of training; the values below are our choices:
  * patch 96: larger than the 71 × 71 receptive field of d = 16, so most
    outputs of a patch see a full window,
  * batch 16 and learning rate 1e-4 with a cosine decay after a short warm-up,
    EDSR's settings,
  * 100k steps at most; early stopping usually ends training first.

Usage:
  python -m experiments.train --config experiments/configs/default.py --workdir runs/default
  (override a field: --config.lr=2e-4)
"""

import dataclasses

import ml_collections

from gdc_jax.core import models


def get_config() -> ml_collections.ConfigDict:
  config = ml_collections.ConfigDict()

  # Data. An empty dataset_dir: the mains make a procedural dataset with data_gen
  # (data_gen/ensure.py, in <workdir>/dataset) from the generate_* fields.
  config.dataset_dir = ""
  config.generate_scenes = 64          # procedural scenes when dataset_dir is empty
  config.generate_views = 2            # viewpoints per scene
  config.generate_resolution = 256     # their side in pixels
  config.generate_test_scenes = 0      # extra held-out scenes (split 'test')
  config.generate_mesh_dir = ""        # '' : procedural shapes only; a folder: + its meshes
  config.generate_mesh_extra = ()      # ((side, scenes, test_scenes), ...): more mesh parts at other sides
  config.generate_workers = 1          # data_gen processes
  config.generate_height_maps = 0      # + procedural height maps (terrain, textures; 0: none)
  config.generate_height_resolution = 256
  config.generate_height_families = ""  # comma-separated data_gen.height_dataset families ('': all)
  config.patch = 96                    # training patch side (pixels)
  config.batch = 16                    # global batch (split across devices and hosts)
  config.mask_fraction = 0.9           # patches centred on a relief pixel with this probability
  config.patches_per_image = 1         # consecutive patches cut from one decoded image
  config.sample_by = "image"           # 'image': images equally likely; 'part': parts of a combined set
  config.augment_flips = True
  config.augment_rotations = True
  config.height_scale_min = 0.5        # h' = clip(s·h + o, 0, 255), s ~ U[min, max]
  config.height_scale_max = 1.0
  config.height_offset_max = 0.5       # o ~ U[−max, max] gray levels, before quantization
  config.jpeg_quality_min = 0          # JPEG'd patches, quality ~ U{min..max} (gdc_jax.core.jpeg)
  config.jpeg_quality_max = 0          # 0: off (rounding only, the paper's setup)
  config.jpeg_projection = False       # JPEG: loss after the coefficient projection (train_step)
  config.bits_min = 0                  # patches at b ~ U{min..max} bits, in units of the step
  config.bits_max = 0                  # 0: 8-bit only (gdc_jax.training.data.make_patch)
  config.image_cache = 0               # decoded images kept in memory (0: all)
  config.data_threads = 4              # grain loader threads per process
  config.data_prefetch = 64            # patches buffered ahead

  # Model (top-level: read by gdc_jax.core.models.ModelConfig.from_config): the defaults of
  # ModelConfig's fields, the one place they are written ('dilated' cycles DilatedNet's).
  model = {field.name: field.default for field in dataclasses.fields(models.ModelConfig)}
  config.init_from = ""                # fine-tune: shipped weights ('default') or a model dir; '': random init
  config.init_grow = False             # init_from may have fewer blocks (new ones start as identity)
  # 'gdcnet' (the paper's) | 'dilated' (more receptive field per FLOP):
  config.architecture = model["architecture"]
  # 'dilated': dilation of each residual block, cycled over depth:
  config.dilations = models.DilatedNet.dilations
  # 'unet': channels per level c_0..c_L (width = c_0; depth = blocks per encoder level), and the
  # blocks per decoder level m_0..m_{L-1} (empty: depth at each):
  config.widths = model["widths"]
  config.decoder_depths = model["decoder_depths"]
  config.width = model["width"]
  config.depth = model["depth"]
  config.bounded = model["bounded"]    # Φ = 0.5·tanh(·); False for the ablation losses
  # config.residual_bound (c of Φ = c·tanh(·), gray levels) is ModelConfig's default 0.5 when
  # absent (absent, so runs from before it resume): set by configs/jpeg.py.
  config.input_offset = model["input_offset"]
  config.input_scale = model["input_scale"]

  # Loss: 'normal' (the paper's), 'height', 'laplacian' or 'gradient', or a
  # weighted sum of them such as 'normal+0.01*laplacian' (gdc_jax.core.losses.parse_loss_spec),
  # plus height_weight · height loss (0: the pure loss). The normal loss does not
  # see a constant offset of Φ, which can drift into tanh saturation; a small
  # height term (e.g. 1e-3) pins the offset.
  config.loss = "normal"
  config.height_weight = 0.0
  # A loss for the first warmup_loss_steps steps ('': none), e.g. 'gradient' before the normal
  # loss when training from scratch (gdc_jax.training.train module doc).
  config.warmup_loss = ""
  config.warmup_loss_steps = 0
  config.saturation_threshold = 0.49   # |Φ| above this counts as saturated (logged)

  # Optimizer (the paper's Adam) and schedule.
  config.adam_b1 = 0.9
  config.adam_b2 = 0.999
  config.adam_eps = 1e-8
  config.lr = 1e-4
  config.schedule = "cosine"           # 'constant' | 'cosine' | 'step'
  config.warmup_steps = 1000
  config.final_lr_fraction = 0.01      # cosine: lr at the last step, as a fraction of lr
  config.decay_steps = 20_000          # step: multiply by decay_rate every decay_steps
  config.decay_rate = 0.5
  config.grad_clip = 0.0               # global-norm clipping (0: off)
  config.steps = 100_000

  # Validation, early stopping, checkpoints, logging.
  config.eval_every = 1000             # steps between validations
  config.eval_split = "val"
  config.eval_crop = 256               # side of the fixed validation crops (0: whole images)
  config.eval_max_images = 64
  config.eval_batch = 4
  # The best model is the one of the best val PSNR: losses differ in scale, PSNR does not.
  config.early_stopping_metric = "psnr_db"  # 'psnr_db' | 'loss' | 'capped_mean_deg' | 'mean_deg'
  config.patience = 10                 # validations without improvement before stopping
  config.min_delta = 0.0               # improvement smaller than this does not count
  config.keep_checkpoints = 1          # latest train states kept
  config.log_every = 100
  config.progress_bar = True           # tqdm bars (training, data generation)

  config.seed = 0
  config.distributed = False           # call jax.distributed.initialize() (multi-host)
  return config
