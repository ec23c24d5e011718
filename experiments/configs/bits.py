"""The bit-depth fine-tune of the shipped GDCNet (gdc_jax/weights/bitdepth), in units of the step.

The 8-bit default model, given 10- or 12-bit levels (window offsets of
gdc_jax.restoration.inference, "Bit depth"), loses 2.5 / 5.4 dB against its input: a
b-bit surface in units of its step is 2^(b − 8) times steeper than the 8-bit
surfaces it was trained on. This config fine-tunes it on patches quantized at
b ~ U{8..12} bits (gdc_jax.training.data.make_patch, config.bits_*), shifted by the
window offset that restore uses, so the network sees at training what it
sees at restore time.

  # stage 1: 8..12 bits from the default (the bitdepth weights of commit 9f3183d)
  python -m experiments.train --config experiments/configs/bits.py --workdir runs/bits \
      --config.dataset_dir=runs/release/data
  # stage 2, the shipped weights: 4..12 bits from stage 1's last step (exported)
  python -m experiments.train --config experiments/configs/bits.py --workdir runs/bits3 \
      --config.dataset_dir=runs/release/data --config.init_from=<stage 1> \
      --config.bits_min=4 --config.steps=2400 --config.eval_every=400

on the release data (experiments/configs/release.py; `python -m
experiments.release` makes it in <workdir>/data). Validation during
training is on 8-bit rounded inputs (gdc_jax.training.data.eval_set): it shows that
8-bit restoration is kept, not how deeper data fares, so the run goes all
its steps (patience 1000) and the last step is exported
(gdc_jax/weights/bitdepth/README.md has how and the test numbers).
"""

import ml_collections

from experiments.configs import jpeg


def get_config() -> ml_collections.ConfigDict:
  config = jpeg.get_config()  # the same network, data and schedule
  config.residual_bound = 0.5
  config.saturation_threshold = 0.49
  config.jpeg_quality_min = 0
  config.jpeg_quality_max = 0
  config.bits_min = 8
  config.bits_max = 12
  config.dataset_dir = ""  # the release data: --config.dataset_dir=runs/release/data
  config.init_from = "default"
  config.steps = 1500
  config.eval_every = 250
  return config
