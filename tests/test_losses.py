"""The four losses: zero at the truth, positive away, finite gradients, masks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gdc_jax.core import losses
from gdc_jax.core import quantize


def _surface(rows=24, cols=24, seed=0):
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[0:rows, 0:cols] / 8.0
  h = 120 + 40 * np.sin(x + rng.uniform(0, 3)) * np.cos(0.7 * y) + 15 * x
  return h.astype(np.float32)[None, ..., None]


@pytest.mark.parametrize("name", sorted(losses.LOSSES))
def test_zero_at_truth_positive_away_finite_gradient(name):
  loss_fn = losses.get_loss(name)
  truth = jnp.asarray(_surface())
  gray = quantize.quantize(truth)
  exact = truth - gray
  assert float(loss_fn(exact, gray, truth)) < 1e-8
  assert float(loss_fn(jnp.zeros_like(truth), gray, truth)) > 1e-6
  for pred in (jnp.zeros_like(truth), exact, jnp.full_like(truth, 0.5)):
    grad = jax.grad(lambda p: loss_fn(p, gray, truth))(pred)
    assert bool(jnp.all(jnp.isfinite(grad)))
  grad = jax.grad(lambda p: loss_fn(p, gray, truth))(jnp.zeros_like(truth))
  assert float(jnp.abs(grad).max()) > 0


@pytest.mark.parametrize("name", sorted(losses.LOSSES))
def test_mask_excludes_invalid_pixels(name):
  loss_fn = losses.get_loss(name)
  truth = jnp.asarray(_surface())
  gray = quantize.quantize(truth)
  pred = truth - gray
  mask = np.ones(truth.shape, bool)
  mask[:, 10:, :, :] = False
  bad_pred = pred.at[:, 14:, :, :].add(0.3)  # errors only where the mask is off
  assert float(loss_fn(bad_pred, gray, truth)) > 1e-6
  assert float(loss_fn(bad_pred, gray, truth, jnp.asarray(mask))) < 1e-8


def test_losses_are_means_independent_of_patch_size():
  truth = _surface(48, 48)
  gray = np.round(truth)
  for name, loss_fn in losses.LOSSES.items():
    big = float(loss_fn(np.zeros_like(truth), gray, truth))
    tiled = np.mean([float(loss_fn(np.zeros((1, 24, 24, 1)), gray[:, r:r + 24, c:c + 24],
                                   truth[:, r:r + 24, c:c + 24]))
                     for r in (0, 24) for c in (0, 24)])
    assert big == pytest.approx(tiled, rel=0.15), name


def test_height_loss_value():
  truth = np.full((1, 4, 4, 1), 10.3, np.float32)
  gray = np.full_like(truth, 10.0)
  np.testing.assert_allclose(float(losses.height_loss(np.zeros_like(truth), gray, truth)), 0.09,
                             rtol=1e-4)


def test_unknown_loss_names_choices():
  with pytest.raises(ValueError, match="normal"):
    losses.get_loss("l1")


def test_a_weighted_loss_spec_is_the_weighted_sum():
  truth = jnp.asarray(_surface())
  gray = quantize.quantize(truth)
  pred = jnp.full_like(truth, 0.1)
  assert losses.parse_loss_spec("normal+0.01*laplacian") == ((1.0, "normal"), (0.01, "laplacian"))
  assert losses.parse_loss_spec(" 2e-3*height + gradient") == ((0.002, "height"), (1.0, "gradient"))
  combined = losses.weighted_loss(losses.parse_loss_spec("normal+0.01*laplacian"))
  expected = losses.normal_loss(pred, gray, truth) + 0.01 * losses.laplacian_loss(pred, gray, truth)
  np.testing.assert_allclose(combined(pred, gray, truth), expected, rtol=1e-6)
  assert losses.weighted_loss(losses.parse_loss_spec("normal")) is losses.normal_loss


@pytest.mark.parametrize("spec, message", [
    ("normal+0.01*lapl", "unknown loss 'lapl'"), ("normal+nan*height", "cannot read"),
    ("normal+-1*height", "finite number >= 0"), ("", "cannot read"), ("normal++height", "cannot read")])
def test_bad_loss_specs_name_the_term(spec, message):
  with pytest.raises(ValueError, match=message):
    losses.parse_loss_spec(spec)


@pytest.mark.parametrize("name", sorted(losses.LOSSES))
def test_losses_refuse_a_single_unbatched_image(name):
  image = jnp.zeros((16, 16, 1))
  with pytest.raises(ValueError, match=r"add a batch axis"):
    losses.get_loss(name)(image, image, image)


def test_losses_refuse_mismatched_shapes():
  with pytest.raises(ValueError, match="shapes differ"):
    losses.normal_loss(jnp.zeros((2, 8, 8, 1)), jnp.zeros((2, 8, 8, 1)), jnp.zeros((2, 8, 9, 1)))
