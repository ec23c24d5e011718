"""PSNR and the normal-angle errors (Eq. 8–9) on hand-built cases."""

import numpy as np
import pytest

from gdc_jax.core import metrics
from gdc_jax.core import quantize


def test_psnr_of_8bit_quantization_of_a_smooth_surface():
  rng = np.random.default_rng(0)
  y, x = np.mgrid[0:256, 0:256] / 256.0
  h = np.zeros_like(x)
  for _ in range(6):
    fx, fy, ph = rng.uniform(1, 6), rng.uniform(1, 6), rng.uniform(0, 2 * np.pi)
    h += rng.uniform(0.5, 1) * np.sin(2 * np.pi * (fx * x + fy * y) + ph)
  h = 20 + 215 * (h - h.min()) / (h.max() - h.min())
  value = metrics.psnr(quantize.quantize(h), h)
  assert value == pytest.approx(10 * np.log10(255**2 * 12), abs=0.01 + 0.3)
  assert value == pytest.approx(58.9, abs=0.3)


def test_psnr_identical_is_infinite_and_mask():
  a = np.zeros((4, 4))
  assert metrics.psnr(a, a) == float("inf")
  b = a.copy()
  b[0, 0] = 255.0
  mask = np.ones((4, 4), bool)
  mask[0, 0] = False
  assert metrics.psnr(b, a, mask) == float("inf")
  assert metrics.psnr(b, a) == pytest.approx(10 * np.log10(16))
  with pytest.raises(ValueError, match="no valid pixel"):
    metrics.psnr(a, a, np.zeros((4, 4), bool))


def _hand_built():
  # Truth: flat. Estimate on a 2×3 grid: h[1, 0] = tan 5° tilts both faces of the
  # first quad by 5°; h[0, 2] = tan 20° tilts both faces of the second quad by 20°.
  truth = np.zeros((2, 3))
  estimate = truth.copy()
  estimate[1, 0] = np.tan(np.radians(5.0))
  estimate[0, 2] = np.tan(np.radians(20.0))
  return estimate, truth


def test_normal_errors_hand_built_case():
  estimate, truth = _hand_built()
  angles = np.asarray(metrics.face_angles_deg(estimate, truth)).reshape(-1)
  np.testing.assert_allclose(angles, [5, 5, 20, 20], atol=1e-4)
  err = metrics.normal_errors(estimate, truth)
  assert err["capped_mean_deg"] == pytest.approx((5 + 5 + 90 + 90) / 4, abs=1e-3)
  assert err["mean_deg"] == pytest.approx(12.5, abs=1e-3)
  assert err["max_deg"] == pytest.approx(20.0, abs=1e-3)
  assert err["bad_percent"] == pytest.approx(50.0)


def test_normal_errors_mask_excludes_faces_touching_invalid_pixels():
  estimate, truth = _hand_built()
  mask = np.ones((2, 3), bool)
  mask[0, 2] = False
  err = metrics.normal_errors(estimate, truth, mask)
  assert err["capped_mean_deg"] == pytest.approx(5.0, abs=1e-3)
  assert err["max_deg"] == pytest.approx(5.0, abs=1e-3)
  assert err["bad_percent"] == 0.0
  with pytest.raises(ValueError, match="no valid face"):
    metrics.normal_errors(estimate, truth, np.zeros((2, 3), bool))


def test_small_angles_are_accurate():
  truth = np.zeros((2, 2))
  estimate = np.full((2, 2), 0.0)
  estimate[0, 1] = np.tan(np.radians(0.01))
  angles = np.asarray(metrics.face_angles_deg(estimate, truth)).reshape(-1)
  np.testing.assert_allclose(angles, [0.01, 0.01], rtol=1e-2)


def test_evaluate_pair_keys():
  estimate, truth = _hand_built()
  out = metrics.evaluate_pair(estimate, truth)
  assert set(out) == {"psnr_db", "capped_mean_deg", "mean_deg", "max_deg", "bad_percent"}


def test_metrics_refuse_batches_with_a_hint():
  batch = np.zeros((2, 16, 16, 1))
  with pytest.raises(ValueError, match="one map at a time"):
    metrics.normal_errors(batch, batch)
  with pytest.raises(ValueError, match="one map at a time"):
    metrics.psnr(batch, batch)
  with pytest.raises(ValueError, match="shapes differ"):
    metrics.psnr(np.zeros((4, 4)), np.zeros((4, 5)))
