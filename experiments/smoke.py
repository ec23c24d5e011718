"""Smoke run: fit a tiny GDCNet to one generated surface and report PSNR.

    python -m experiments.smoke [--steps 150] [--size 64]

A self-contained check that the model, a loss and optax work together on
this machine; the real experiments are train.py and ablate_losses.py.
"""

from absl import app
from absl import flags
import jax
import jax.numpy as jnp
import numpy as np
import optax

from gdc_jax import losses, metrics, models, quantize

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


def main(argv):
  del argv
  truth = smooth_surface(_SIZE.value)
  gray = np.asarray(quantize.quantize(truth))
  model = models.GDCNet(width=16, depth=4, bounded=True)
  params = models.init_params(model, jax.random.key(0))
  opt = optax.adam(1e-3, b1=0.9, b2=0.999, eps=1e-8)
  opt_state = opt.init(params)
  loss_fn = losses.get_loss(_LOSS.value)
  g, t = jnp.asarray(gray)[None, ..., None], jnp.asarray(truth)[None, ..., None]

  @jax.jit
  def step(params, opt_state):
    loss, grads = jax.value_and_grad(lambda p: loss_fn(model.apply({"params": p}, g), g, t))(params)
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss

  for i in range(_STEPS.value):
    params, opt_state, loss = step(params, opt_state)
    if i % 50 == 0 or i == _STEPS.value - 1:
      print(f"step {i:4d}  {_LOSS.value} loss {float(loss):.5f}")
  restored = np.asarray(g + model.apply({"params": params}, g))[0, ..., 0]
  before = metrics.evaluate_pair(gray, truth)
  after = metrics.evaluate_pair(restored, truth)
  print(f"8-bit input : PSNR {before['psnr_db']:.2f} dB, capped-mean normal error "
        f"{before['capped_mean_deg']:.2f} deg")
  print(f"GDCNet tiny : PSNR {after['psnr_db']:.2f} dB, capped-mean normal error "
        f"{after['capped_mean_deg']:.2f} deg  (consistent: {quantize.is_consistent(restored, gray)})")


if __name__ == "__main__":
  app.run(main)
