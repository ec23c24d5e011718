"""Tests of the classical comparators (small 32–48 px maps, a few seconds in all)."""

import dataclasses

import numpy as np
import pytest

from gdc_jax.evaluation import baselines
from gdc_jax.core import metrics
from gdc_jax.core import quantize

SIZE = 40


def smooth_surface(size=SIZE, seed=0):
  """A smooth relief in gray levels: paraboloid + low-frequency waves.

  Slopes stay under about 1 gray level per pixel, the regime where the
  quantization cell says most about the surface.
  """
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[0:size, 0:size] / size
  phase = rng.uniform(0, 2 * np.pi, 2)
  amplitude = size / 4.0
  return (100.0 + amplitude * (((x - 0.4) ** 2 + (y - 0.55) ** 2)
                               + 0.5 * np.sin(3.0 * x + 2.0 * y + phase[0])
                               + 0.3 * np.cos(2.5 * y - 1.5 * x + phase[1])))


@pytest.fixture(scope="module")
def pair():
  truth = smooth_surface()
  return np.round(truth), truth


def block_mask(size=SIZE):
  mask = np.ones((size, size), bool)
  mask[5:15, 20:32] = False
  mask[-3:, :4] = False
  return mask


def runnable(name):
  marks = []
  if name == "bm3d":
    marks.append(pytest.mark.skipif(not baselines.bm3d_available(),
                                    reason="optional `bm3d` package not installed"))
  return pytest.param(name, marks=marks)


ALL = [runnable(name) for name in baselines.BASELINES]


@pytest.mark.parametrize("name", ALL)
def test_output_shape_dtype_finite(name, pair):
  gray, _ = pair
  out = baselines.run_baseline(name, gray)
  assert out.shape == gray.shape
  assert out.dtype == np.float32
  assert np.all(np.isfinite(out))


@pytest.mark.parametrize("name", ALL)
def test_mask_keeps_invalid_and_ignores_their_values(name, pair):
  gray, _ = pair
  mask = block_mask()
  out = baselines.run_baseline(name, gray, mask)
  np.testing.assert_array_equal(out[~mask], gray[~mask].astype(np.float32))
  # Valid pixels must not see what the invalid ones hold (NaN = "no data").
  other = gray.copy()
  other[~mask] = np.nan
  out_nan = baselines.run_baseline(name, other, mask)
  assert np.all(np.isnan(out_nan[~mask]))
  np.testing.assert_allclose(out_nan[mask], out[mask], rtol=0, atol=1e-4)


def test_identity_returns_input(pair):
  gray, _ = pair
  np.testing.assert_array_equal(baselines.run_baseline("8bit", gray), gray.astype(np.float32))


@pytest.mark.parametrize("name, min_gain_db", [("box", 3.0), ("box_thin_plate", 10.0),
                                               ("box_tv", 1.0)])
def test_box_stays_in_cell_and_beats_8bit(name, min_gain_db, pair):
  gray, truth = pair
  out = baselines.run_baseline(name, gray)
  assert np.all(np.abs(out.astype(np.float64) - gray) <= 0.5 + 1e-5)
  # Solutions sit on the cell faces (ties of round-half-even); a cell shrunk
  # by 0.01 gives an estimate that re-quantizes to the input exactly.
  inner = baselines.run_baseline(name, gray, half_width_gray=0.49)
  assert quantize.is_consistent(inner, gray)
  gain_db = metrics.psnr(out, truth) - metrics.psnr(gray, truth)
  assert gain_db > min_gain_db, gain_db


def test_box_thin_plate_recovers_a_tilted_plane():
  # A plane lies in its own cell and has zero thin-plate energy, so it is
  # the minimizer; the solver must get close to it.
  y, x = np.mgrid[0:32, 0:32]
  truth = 100.0 + 0.37 * x + 0.21 * y
  out = baselines.run_baseline("box_thin_plate", np.round(truth))
  assert metrics.psnr(out, truth) > 80.0


def test_box_free_boundary_at_invalid_pixels(pair):
  # An invalid column cuts the map in two: the left part's solution must not
  # depend on the right part (no smoothing across invalid pixels). The two
  # halves share only the solver's momentum restarts, so converged solutions
  # agree.
  gray, _ = pair
  mask = np.ones_like(gray, bool)
  mask[:, 20] = False
  changed = gray.copy()
  changed[:, 21:] = np.round(changed[:, 21:] * 0.5 + 40.0)
  for energy, iterations in (("dirichlet", 1000), ("thin_plate", 3000)):
    a = baselines.box_smoother(gray, mask, energy=energy, iterations=iterations)
    b = baselines.box_smoother(changed, mask, energy=energy, iterations=iterations)
    np.testing.assert_allclose(a[:, :20], b[:, :20], rtol=0, atol=1e-3, err_msg=energy)


@pytest.mark.parametrize("name", ["gaussian", "bilateral", "guided", "nlm", "tv"])
def test_filters_keep_a_plane_in_the_interior(name):
  # Symmetric filters reproduce linear functions away from the borders; a
  # shifted window (scikit-image 0.26's bilateral) would not.
  y, x = np.mgrid[0:40, 0:40]
  plane = 100.0 + 0.7 * x + 0.3 * y
  out = baselines.run_baseline(name, plane)
  np.testing.assert_allclose(out[10:-10, 10:-10], plane[10:-10, 10:-10], rtol=0, atol=2e-3)


def test_tune_picks_from_grid_and_returns_table():
  pairs = []
  for seed in (1, 2):
    truth = smooth_surface(32, seed)
    pairs.append((np.round(truth), truth, None))
  grid = {"sigma_px": (0.3, 1.0, 6.0)}
  best, table = baselines.tune("gaussian", pairs, metric="psnr", grid=grid)
  assert best["sigma_px"] in grid["sigma_px"]
  assert len(table) == 3
  assert [row["params"]["sigma_px"] for row in table] == list(grid["sigma_px"])
  assert all(len(row["scores"]) == 2 and row["metric"] == "psnr" for row in table)
  assert best == max(table, key=lambda row: row["score"])["params"]
  assert best["sigma_px"] == 1.0  # 0.3 barely smooths, 6 flattens the relief

  best_n, table_n = baselines.tune("gaussian", pairs, metric="normal", grid=grid)
  assert best_n == min(table_n, key=lambda row: row["score"])["params"]


def test_tune_default_grid_and_gridless_baseline():
  truth = smooth_surface(32)
  pairs = [(np.round(truth), truth, None)]
  best, table = baselines.tune("tv", pairs)
  assert len(table) == len(baselines.get_baseline("tv").param_grid())
  assert best["weight_gray"] in baselines.get_baseline("tv").grid["weight_gray"]
  best, table = baselines.tune("8bit", pairs)
  assert best == {} and len(table) == 1


def test_tune_bad_arguments():
  truth = smooth_surface(32)
  pairs = [(np.round(truth), truth, None)]
  with pytest.raises(ValueError, match="metric"):
    baselines.tune("gaussian", pairs, metric="ssim")
  with pytest.raises(ValueError, match="validation pair"):
    baselines.tune("gaussian", [])
  with pytest.raises(ValueError, match="sigma"):
    baselines.tune("gaussian", pairs, grid={"sigma": (1.0,)})


@pytest.mark.parametrize("name", ["gaussian", "box", "nlm"])
def test_bad_input_raises_clear_error(name, pair):
  gray, _ = pair
  with pytest.raises(ValueError, match="2-D"):
    baselines.run_baseline(name, gray[None])
  with pytest.raises(ValueError, match="2-D"):
    baselines.run_baseline(name, gray[0])
  bad = gray.copy()
  bad[3, 4] = np.nan
  with pytest.raises(ValueError, match="non-finite"):
    baselines.run_baseline(name, bad)
  bad[3, 4] = np.inf
  with pytest.raises(ValueError, match="non-finite"):
    baselines.run_baseline(name, bad)
  with pytest.raises(ValueError, match="mask shape"):
    baselines.run_baseline(name, gray, np.ones((3, 3), bool))
  with pytest.raises(ValueError, match="no valid pixel"):
    baselines.run_baseline(name, gray, np.zeros_like(gray, bool))


def test_unknown_names_raise(pair):
  gray, _ = pair
  with pytest.raises(ValueError, match="unknown baseline"):
    baselines.run_baseline("wnnm", gray)
  with pytest.raises(ValueError, match="unknown parameter"):
    baselines.run_baseline("gaussian", gray, sigma=2.0)
  with pytest.raises(ValueError, match="unknown box energy"):
    baselines.box_smoother(gray, energy="elastic")


def test_unavailable_baseline_says_so(monkeypatch, pair):
  gray, _ = pair
  off = dataclasses.replace(baselines.BASELINES["bm3d"], available=lambda: False)
  monkeypatch.setitem(baselines.BASELINES, "bm3d", off)
  assert "bm3d" not in baselines.available_baselines()
  with pytest.raises(RuntimeError, match="not available"):
    baselines.run_baseline("bm3d", gray)


def test_bm3d_denoises_when_installed(pair):
  pytest.importorskip("bm3d")
  gray, truth = pair
  out = baselines.run_baseline("bm3d", gray)
  assert metrics.psnr(out, truth) > metrics.psnr(gray, truth)


def test_parameters_are_in_gray_levels(pair):
  # Shifting heights must shift the output (no hidden [0, 1] assumption).
  gray, _ = pair
  for name in ("tv", "nlm", "wavelet", "bilateral", "guided"):
    a = baselines.run_baseline(name, gray)
    b = baselines.run_baseline(name, gray + 17.0)
    np.testing.assert_allclose(b, a + 17.0, rtol=0, atol=2e-3)
