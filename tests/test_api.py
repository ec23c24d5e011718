"""The one-call API: gdc_jax.restore and gdc_jax.load_model with the shipped weights."""

import subprocess
import sys

import numpy as np
import pytest

import gdc_jax
from gdc_jax.restoration import registry


def _relief(side: int = 48) -> tuple[np.ndarray, np.ndarray]:
  """A smooth dome in gray levels (float truth) and its 8-bit rounding."""
  y, x = np.mgrid[0:side, 0:side] / (side - 1)
  truth = 60.0 + 120.0 * np.exp(-((x - 0.5) ** 2 + (y - 0.4) ** 2) / 0.08) + 7.3 * x
  return truth.astype(np.float32), np.round(truth).astype(np.uint8)


def test_import_does_not_import_jax():
  code = "import sys, gdc_jax; print('jax' in sys.modules)"
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
  assert out.stdout.strip() == "False"


def test_restore_array_with_shipped_weights():
  truth, gray = _relief()
  restored = gdc_jax.restore(gray)
  assert restored.shape == gray.shape and restored.dtype == np.float32
  np.testing.assert_array_equal(np.round(restored), gray)
  mse_in = np.mean((gray - truth) ** 2)
  mse_out = np.mean((restored - truth) ** 2)
  assert mse_out < 0.5 * mse_in, (mse_in, mse_out)


def test_restore_batch_equals_single_images():
  _, gray = _relief(40)
  batch = np.stack([gray, gray[::-1]])
  restored = gdc_jax.restore(batch)
  np.testing.assert_allclose(restored[1], gdc_jax.restore(gray[::-1]), atol=1e-5)


def test_load_model_is_cached_and_named():
  model = gdc_jax.load_model("default")
  assert model is gdc_jax.load_model(registry.model_dir("default"))
  assert model.config.depth >= 1
  assert gdc_jax.restore(_relief(32)[1], model=model).shape == (32, 32)


@pytest.mark.parametrize("shape, match", [
    ((32, 32, 1), r"pass gray\[\.\.\., 0\]"),
    ((2, 3, 32, 32), r"\[H, W\] or \[N, H, W\]"),
    ((32,), r"\[H, W\] or \[N, H, W\]"),
])
def test_restore_refuses_wrong_shapes(shape, match):
  with pytest.raises(ValueError, match=match):
    gdc_jax.restore(np.zeros(shape, np.uint8))


def test_restore_refuses_out_of_range_integers():
  with pytest.raises(ValueError, match="outside the 8-bit range"):
    gdc_jax.restore(np.full((32, 32), 1000, np.uint16), bits=8)
  with pytest.raises(ValueError, match="bits must be in 1..16"):
    gdc_jax.restore(np.zeros((32, 32), np.uint8), bits=17)


def test_load_model_unknown_name():
  with pytest.raises(FileNotFoundError, match="neither a shipped model"):
    gdc_jax.load_model("no-such-model")


def test_restore_ensemble_keeps_consistency_and_helps():
  truth, gray = _relief(40)
  plain = gdc_jax.restore(gray)
  ens = gdc_jax.restore(gray, ensemble=True)
  np.testing.assert_array_equal(np.round(ens), gray)
  assert not np.allclose(ens, plain)
  assert np.mean((ens - truth) ** 2) < np.mean((gray - truth) ** 2)
