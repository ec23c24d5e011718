"""Per-computation XLA options: Eigen convolutions on CPU, same results as XLA's default."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gdc_jax.core import compile_options
from gdc_jax.core import models


def _conv(x, k):
  return jax.lax.conv_general_dilated(x, k, (1, 1), "SAME",
                                      dimension_numbers=("NHWC", "HWIO", "NHWC"))


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="CPU-only option")
def test_cpu_convolutions_leave_ynnpack():
  options = compile_options.compiler_options()
  assert options == compile_options.CPU_CONV_OPTIONS
  x, k = jnp.zeros((1, 16, 16, 32)), jnp.zeros((3, 3, 32, 32))  # C = 8 never goes to YNNPACK
  ours_hlo = compile_options.jit(_conv).lower(x, k).compile().as_text()
  # Ours keeps XLA's own convolution whatever jaxlib's default does (its default lowers
  # such convolutions into a YNNPACK fusion today: benchmarks.run measures which is faster).
  assert "ynn_fusion" not in ours_hlo and "convolution(" in ours_hlo


def test_gdcnet_agrees_with_the_default_compilation():
  model = models.GDCNet(width=8, depth=2)
  params = models.init_params(model, jax.random.key(0), patch=8)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(1), len(leaves))
  params = jax.tree_util.tree_unflatten(
      tree, [x + 0.3 * jax.random.normal(key, x.shape) for x, key in zip(leaves, keys)])
  gray = np.random.default_rng(0).integers(0, 256, (2, 24, 20, 1)).astype(np.float32)
  apply = lambda p, g: model.apply({"params": p}, g)  # noqa: E731
  expected = np.asarray(jax.jit(apply)(params, gray))
  np.testing.assert_allclose(np.asarray(compile_options.jit(apply)(params, gray)), expected,
                             rtol=1e-5, atol=1e-6)
  assert np.abs(expected).max() > 1e-3
