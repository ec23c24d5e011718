"""Smoke run: fit a tiny GDCNet to one generated surface and report PSNR.

    python -m experiments.smoke [--steps 150] [--size 64] [--loss height]

A self-contained check that the model, a loss and the library's optimizer and
train step (gdc_jax.training.train, configured by experiments/configs/tiny.py with a
constant learning rate) work together on this machine; the real experiments
are train.py and ablate_losses.py.
"""

import functools

from absl import flags
import jax
import numpy as np

from experiments.configs import tiny
from gdc_jax import errors
from gdc_jax.core import metrics
from gdc_jax.core import models
from gdc_jax.core import quantize
from gdc_jax.training import train

_STEPS = flags.DEFINE_integer("steps", 150, "Adam steps.")
_SIZE = flags.DEFINE_integer("size", 64, "Surface side in pixels.")
_LOSS = flags.DEFINE_string("loss", "height", "Loss name.")


def smooth_surface(size: int, seed: int = 0) -> np.ndarray:
  """A smooth random relief in gray levels [20, 235], [size, size]."""
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[0:size, 0:size] / size
  h = sum(rng.uniform(0.3, 1) * np.sin(2 * np.pi * (rng.uniform(0.5, 2) * x + rng.uniform(0.5, 2) * y)
                                       + rng.uniform(0, 6)) for _ in range(4))
  return (20 + 215 * (h - h.min()) / (h.max() - h.min())).astype(np.float32)


def smoke_config(loss: str):
  """tiny.py (width 16, depth 4, bounded, Adam at 1e-3) with a constant learning rate."""
  config = tiny.get_config()
  config.loss = loss
  config.schedule = "constant"
  return config


def main(argv):
  del argv
  config = smoke_config(_LOSS.value)
  truth = smooth_surface(_SIZE.value)
  gray = np.asarray(quantize.quantize(truth))
  batch = {"gray": gray[None, ..., None], "truth": truth[None, ..., None],
           "mask": np.ones_like(truth)[None, ..., None]}
  model = models.make_model(config)
  optimizer = train.make_optimizer(config)
  state = train.init_train_state(config, model, optimizer, train.make_mesh())
  step = jax.jit(functools.partial(
      train.train_step, model=model, optimizer=optimizer,
      loss_fn=train.make_loss_fn(config.loss, config.height_weight),
      saturation_threshold=config.saturation_threshold), donate_argnums=0)
  for i in range(_STEPS.value):
    state, step_metrics = step(state, batch)
    if i % 50 == 0 or i == _STEPS.value - 1:
      print(f"step {i:4d}  {config.loss} loss {float(step_metrics['loss']):.5f}")
  residual = model.apply({"params": state.params}, batch["gray"])
  restored = np.asarray(batch["gray"] + residual)[0, ..., 0]
  before = metrics.evaluate_pair(gray, truth)
  after = metrics.evaluate_pair(restored, truth)
  print(f"8-bit input : PSNR {before['psnr_db']:.2f} dB, capped-mean normal error "
        f"{before['capped_mean_deg']:.2f} deg")
  print(f"GDCNet tiny : PSNR {after['psnr_db']:.2f} dB, capped-mean normal error "
        f"{after['capped_mean_deg']:.2f} deg  (consistent: {quantize.is_consistent(restored, gray)})")


if __name__ == "__main__":
  errors.run(main, "experiments.smoke")
