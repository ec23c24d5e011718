"""A bit-depth fine-tune of the shipped GDCNet: 8..12-bit inputs, in units of the step.

The 8-bit default model, given 10- or 12-bit levels (window offsets of
gdc_jax.inference, "Bit depth"), loses 2.5 / 5.4 dB against its input: a
b-bit surface in units of its step is 2^(b − 8) times steeper than the 8-bit
surfaces it was trained on. This config fine-tunes it on patches quantized at
b ~ U{8..12} bits (gdc_jax.data.make_patch, config.bits_*), shifted by the
window offset that restore uses, so the network sees at training what it
sees at restore time.

  nice -n 5 python -m experiments.train --config experiments/configs/bits.py --workdir runs/bits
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
  config.init_from = "default"
  config.steps = 600
  config.eval_every = 200
  return config
