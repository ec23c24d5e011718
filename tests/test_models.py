"""GDCNet: bounded output, parameter count, receptive field."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
import hypothesis.strategies as st

from gdc_jax import models


def _perturbed_params(model, seed=0, scale=1.0, patch=16):
  params = models.init_params(model, jax.random.key(seed), patch=patch)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
  leaves = [x + scale * 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
  return jax.tree_util.tree_unflatten(tree, leaves)


def test_default_parameter_count_is_stated():
  model = models.GDCNet()
  shapes = jax.eval_shape(lambda: models.init_params(model, jax.random.key(0), patch=8))
  assert models.count_params(shapes) == 1_219_841


def test_zero_initialised_output_returns_the_input():
  model = models.GDCNet(width=8, depth=2)
  params = models.init_params(model, jax.random.key(0))
  out = model.apply({"params": params}, jnp.full((1, 8, 8, 1), 77.0))
  assert out.shape == (1, 8, 8, 1)
  np.testing.assert_array_equal(np.asarray(out), 0.0)


@settings(max_examples=10, deadline=None)
@given(st.sampled_from([0.0, 255.0, 1e4, -1e4]), st.integers(0, 3))
def test_bounded_residual_stays_in_half_cell_for_extreme_inputs(level, seed):
  model = models.GDCNet(width=8, depth=2)
  params = _perturbed_params(model, seed, scale=10.0)
  rng = np.random.default_rng(seed)
  gray = np.where(rng.random((2, 12, 12, 1)) < 0.5, level, 255.0 - level).astype(np.float32)
  out = np.asarray(model.apply({"params": params}, gray))
  assert np.all(np.isfinite(out))
  assert np.all(np.abs(out) <= models.RESIDUAL_BOUND)


def test_unbounded_model_can_leave_the_cell():
  model = models.GDCNet(width=8, depth=2, bounded=False)
  params = _perturbed_params(model, scale=10.0)
  gray = np.random.default_rng(0).uniform(0, 255, (1, 12, 12, 1)).astype(np.float32)
  out = np.asarray(model.apply({"params": params}, gray))
  assert np.abs(out).max() > 0.5


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_receptive_field_measured_from_gradient_support(depth):
  model = models.GDCNet(width=4, depth=depth, bounded=False)
  size = 4 * depth + 7 + 10
  params = _perturbed_params(model, patch=size)
  centre = size // 2

  def centre_output(gray):
    return model.apply({"params": params}, gray)[0, centre, centre, 0]

  gray = np.random.default_rng(1).uniform(0, 255, (1, size, size, 1)).astype(np.float32)
  grad = np.asarray(jax.grad(centre_output)(jnp.asarray(gray)))[0, ..., 0]
  rows, cols = np.nonzero(np.abs(grad) > 0)
  side = rows.max() - rows.min() + 1
  assert side == cols.max() - cols.min() + 1 == models.receptive_field(depth) == 4 * depth + 7


def test_rejects_wrong_input_shape():
  model = models.GDCNet(width=4, depth=1)
  with pytest.raises(ValueError, match=r"\[B, H, W, 1\]"):
    model.init(jax.random.key(0), jnp.zeros((8, 8)))


def test_model_config_round_trip_from_mapping():
  cfg = models.ModelConfig.from_config({"width": 16, "depth": 3, "bounded": False, "lr": 1e-3})
  assert cfg == models.ModelConfig(width=16, depth=3, bounded=False)
  assert models.make_model(cfg).width == 16
