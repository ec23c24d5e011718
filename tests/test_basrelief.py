"""Tests of data_gen.basrelief: Poisson solver, compressor, range fitting."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_gen import basrelief


def _smooth_height(rows=40, cols=56):
  y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
  return 30 * np.sin(x / 9.0) * np.cos(y / 7.0) + 0.02 * (x - 20) ** 2 + 5 * np.exp(-((x - 30) ** 2 + (y - 15) ** 2) / 40)


def _neumann_laplacian(h):
  padded = np.pad(h, 1, mode="edge")  # reflected border: a missing neighbour equals the pixel.
  return (padded[1:-1, :-2] + padded[1:-1, 2:] + padded[:-2, 1:-1] + padded[2:, 1:-1] - 4 * h)


def test_poisson_recovers_height_from_exact_gradients():
  height = _smooth_height()
  gx, gy = height[:, 1:] - height[:, :-1], height[1:, :] - height[:-1, :]
  recovered = basrelief.solve_poisson(gx, gy)
  # Known up to a constant; float64 DCT round-off only.
  np.testing.assert_allclose(recovered - recovered.mean(), height - height.mean(), atol=1e-9)


def test_screened_poisson_solves_its_equation():
  rng = np.random.default_rng(0)
  gx, gy = rng.normal(size=(25, 30)), rng.normal(size=(24, 31))  # H = 25, W = 31
  mu = 0.3
  h = basrelief.solve_poisson(gx, gy, screen_weight=mu)
  np.testing.assert_allclose(_neumann_laplacian(h) - mu * h, basrelief.divergence(gx, gy), atol=1e-9)


def _analytic_normals(height_fn, rows, cols, eps=1e-5):
  y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
  fx = (height_fn(x + eps, y) - height_fn(x - eps, y)) / (2 * eps)
  fy = (height_fn(x, y + eps) - height_fn(x, y - eps)) / (2 * eps)
  n = np.stack([-fx, -fy, np.ones_like(fx)], -1)
  return n / np.linalg.norm(n, axis=-1, keepdims=True), height_fn(x, y)


def test_relief_without_compression_is_the_scaled_height():
  fn = lambda x, y: 6 * np.exp(-((x - 25) ** 2 + (y - 20) ** 2) / 120) + 0.05 * x  # noqa: E731
  normals, height = _analytic_normals(fn, 40, 50)
  params = basrelief.ReliefParams(alpha=0.0)
  out = basrelief.relief_from_normals(normals, np.ones((40, 50)), params=params)
  expected = 255 * (height - height.min()) / np.ptp(height)
  assert np.abs(out["height"] - expected).max() < 0.5  # gray levels; edge averaging is 2nd order.


@settings(max_examples=30, deadline=None)
@given(x=st.floats(0, 1e3), a1=st.floats(0, 50), a2=st.floats(0, 50))
def test_compression_is_monotone(x, a1, a2):
  lo, hi = sorted((a1, a2))
  c = lambda a, v: float(basrelief.compress_magnitude(np.array(v), a))  # noqa: E731
  assert c(hi, x) <= c(lo, x) + 1e-12 <= x + 2e-12     # decreasing in α, never amplifies
  assert c(lo, x) <= c(lo, x * 1.5 + 0.1) + 1e-12       # increasing in |g|


def _sphere_normals(size=48, radius=20.0):
  c = (np.arange(size) + 0.5) - size / 2
  u, v = c[None, :] + 0 * c[:, None], c[:, None] + 0 * c[None, :]
  r2 = (u**2 + v**2) / radius**2
  coverage = (r2 < 1).astype(np.float64)
  nz = np.sqrt(np.maximum(1 - r2, 0))
  normals = np.where(coverage[..., None] > 0, np.stack([u / radius, v / radius, nz], -1), [0, 0, 1])
  depth = np.where(coverage > 0, -radius * nz, 0.0)
  return normals, coverage, depth


def test_relief_range_shrinks_with_alpha_and_stays_in_gray_range():
  normals, coverage, depth = _sphere_normals()
  ranges = []
  for alpha in (0.0, 1.0, 4.0, 16.0):
    out = basrelief.relief_from_normals(normals, coverage, depth, 1.0, basrelief.ReliefParams(alpha=alpha))
    h = out["height"]
    assert h.dtype == np.float32 and h.min() >= 0 and h.max() == pytest.approx(255)
    assert np.all(h[coverage == 0] == 0)
    ranges.append(out["raw_range_px"])
  assert all(a > b for a, b in zip(ranges, ranges[1:])), ranges


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), alpha=st.floats(0, 20), boost=st.floats(0, 2), mu=st.floats(0, 0.1))
def test_relief_of_any_normal_field_is_inside_gray_range(seed, alpha, boost, mu):
  rng = np.random.default_rng(seed)
  n = rng.normal(size=(20, 24, 3))
  n[..., 2] = np.abs(n[..., 2])
  n /= np.linalg.norm(n, axis=-1, keepdims=True)
  coverage = rng.random((20, 24))
  depth = rng.normal(size=(20, 24)) * 5
  params = basrelief.ReliefParams(alpha=alpha, detail_boost=boost, screen_weight=mu)
  out = basrelief.relief_from_normals(n, coverage, depth, 1.0, params)
  h, mask = out["height"], out["mask"]
  assert np.all(np.isfinite(h)) and h.min() >= 0 and h.max() <= 255
  assert np.all(h[~mask] == 0)


def test_depth_discontinuity_is_suppressed():
  # A flat square floating 30 px above a flat floor: all normals face the viewer, the
  # depth jumps at the square's border. No gradient anywhere → no relief.
  normals = np.zeros((32, 32, 3))
  normals[..., 2] = 1
  depth = np.full((32, 32), 100.0)
  depth[8:24, 8:24] = 70.0
  coverage = np.ones((32, 32))
  coverage[:2] = 0  # some background so the level is defined.
  rng = np.random.default_rng(1)
  tilt = normals.copy()
  tilt[..., :2] = rng.normal(scale=1e-3, size=(32, 32, 2))  # tiny slopes everywhere.
  params = basrelief.ReliefParams(alpha=0.0)
  out = basrelief.relief_from_normals(tilt, coverage, depth, 1.0, params)
  assert out["suppressed_edges"] == 4 * 16
  p, q = basrelief.normals_to_gradients(tilt)
  keep_x, keep_y = basrelief.kept_edges(p, q, coverage > 0.5, -depth, params)
  assert not keep_x[8:24, 7].any() and not keep_x[8:24, 23].any()
  assert keep_x[8:24, 8:22].all()


def test_grazing_normals_are_finite():
  normals = np.zeros((8, 8, 3))
  normals[..., 0] = 1.0  # n_z = 0 exactly
  p, q = basrelief.normals_to_gradients(normals, min_nz=0.05)
  assert np.all(np.isfinite(p)) and np.abs(p).max() == pytest.approx(20.0)
