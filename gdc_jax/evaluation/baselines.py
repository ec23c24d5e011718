"""Classical comparators for decontouring 8-bit height maps.

Every baseline maps an 8-bit height map h_g (float [H, W], gray levels) to a
restored float map ĥ (float32 [H, W], gray levels):

  fn(gray, mask=None, **params) -> restored

Conventions shared by all of them:
  * Parameters are stated in gray levels (``*_gray``), gray levels squared
    (``*_gray2``) or pixels (``*_px``). The quantization error is uniform on
    [−0.5, 0.5], so its standard deviation is 1/√12 ≈ 0.289 gray levels: the
    natural noise level for the denoisers.
  * scikit-image (TV, non-local means, wavelets) and bm3d work on u = (h − min h) / S with
    S = max(255, max h − min h), so u lies in [0, 1] as those libraries assume
    (skimage's wavelet denoising clips to it); a parameter given in
    gray levels is passed as value / S, and the result is mapped back with
    ĥ = min h + S·u.
  * ``mask`` [H, W] bool, True = valid. Invalid pixels keep their input value
    (they may hold NaN) and no valid pixel is influenced by them: Gaussian,
    bilateral and guided filters use mask-normalized sums, the box-constrained smoothers drop
    every edge that touches an invalid pixel (a free, Neumann boundary), and
    the scikit-image / bm3d filters see invalid pixels filled with the nearest
    valid value.
  * Bad input (not 2-D, a mask of another shape, non-finite values at valid
    pixels, no valid pixel) raises ValueError naming the problem.

The registry :data:`BASELINES` holds each method with its default parameters
and a small grid; :func:`tune` picks parameters on validation pairs (never
test images) by grid search over that grid with :mod:`gdc_jax.core.metrics`.

The box-constrained smoother is not among the paper's comparators; it is the
classical answer to Eq. 1: the smoothest surface inside the quantization cell
h_g − ½ ≤ ĥ ≤ h_g + ½ (solved by gdc_jax.restoration.refine.cell_solve, which
the refinement after the network shares).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import itertools
import math
from typing import Any, Callable, Sequence

import numpy as np
from scipy import ndimage

from gdc_jax.core import metrics
from gdc_jax.core import quantize
from gdc_jax.restoration import refine

QUANT_STD_GRAY = 1.0 / math.sqrt(12.0)  # std of uniform [−0.5, 0.5]: 0.2887
# Least S, gray levels per unit of the libraries' [0, 1] intensities: the 8-bit full scale is 1.
UNIT_SCALE_GRAY = quantize.MAX_LEVEL_8BIT

BaselineFn = Callable[..., np.ndarray]


def fill_invalid(gray: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
  """Copies to every invalid pixel the value of its nearest valid pixel (Euclidean)."""
  if mask is None:
    return gray
  _, (rows, cols) = ndimage.distance_transform_edt(~mask, return_indices=True)
  return gray[rows, cols]


def _to_unit(height: np.ndarray) -> tuple[np.ndarray, float, float]:
  """u = (h − lo)/S in [0, 1], S = max(255, range); returns (u, lo, S)."""
  lo = float(height.min())
  scale = max(UNIT_SCALE_GRAY, float(height.max()) - lo)
  return (height - lo) / scale, lo, scale


def _unit_filter(apply: Callable[[np.ndarray, float], np.ndarray]) -> BaselineFn:
  """Wraps `apply(u, scale) -> u'`, a filter on unit-range images, into a baseline."""

  def fn(gray, mask=None, **params):
    gray, mask = refine.check_inputs(gray, mask)
    u, lo, scale = _to_unit(fill_invalid(gray, mask))
    out = lo + scale * np.asarray(apply(u, scale, **params), np.float64)
    return refine.finish(out, gray, mask)

  functools.update_wrapper(fn, apply)
  return fn


# --- identity -------------------------------------------------------------------


def identity(gray, mask=None) -> np.ndarray:
  """The 8-bit input itself, ĥ = h_g (the row every table compares against)."""
  gray, mask = refine.check_inputs(gray, mask)
  return refine.finish(gray, gray, mask)


# --- linear and edge-aware filters ------------------------------------------------


def _masked_mean_filter(filt: Callable[[np.ndarray], np.ndarray], values: np.ndarray,
                        mask: np.ndarray | None) -> np.ndarray:
  """Normalized convolution filt(m·v) / filt(m): a local mean of valid pixels only."""
  if mask is None:
    return filt(values)
  weight = mask.astype(np.float64)
  num = filt(np.where(mask, values, 0.0))
  den = filt(weight)
  return num / np.maximum(den, 1e-12)


def gaussian(gray, mask=None, sigma_px: float = 1.0) -> np.ndarray:
  """Gaussian smoothing, ĥ = G_σ * h_g (σ in pixels, reflecting borders).

  With a mask, ĥ = G_σ * (m·h_g) / G_σ * m (normalized convolution).
  """
  gray, mask = refine.check_inputs(gray, mask)
  filt = functools.partial(ndimage.gaussian_filter, sigma=float(sigma_px), mode="reflect")
  offset = float(np.mean(gray if mask is None else gray[mask]))
  out = offset + _masked_mean_filter(filt, gray - offset, mask)
  return refine.finish(out, gray, mask)


def guided(gray, mask=None, radius_px: int = 2, eps_gray2: float = 0.1) -> np.ndarray:
  """Self-guided filter of He, Sun & Tang (2013), guide I = input p = h_g.

  With f the (2r+1)² box mean:
    a = var_f(I) / (var_f(I) + ε),  b = f(I) − a·f(I),  ĥ = f(a)·I + f(b),
  var_f(I) = f(I²) − f(I)². ε is in gray levels²: regions whose local variance
  is well below ε are smoothed, steps well above it are kept.
  With a mask every box mean is over valid pixels only.
  """
  gray, mask = refine.check_inputs(gray, mask)
  radius_px = int(radius_px)
  if radius_px < 1:
    raise ValueError(f"radius_px must be >= 1, got {radius_px}")
  size = 2 * radius_px + 1
  box = functools.partial(ndimage.uniform_filter, size=size, mode="reflect")
  mean = functools.partial(_masked_mean_filter, box, mask=mask)
  offset = float(np.mean(gray if mask is None else gray[mask]))
  guide = np.where(mask, gray, offset) if mask is not None else gray
  guide = guide - offset  # centred, so f(I²) − f(I)² does not cancel catastrophically
  mean_i = mean(guide)
  var_i = np.maximum(mean(guide * guide) - mean_i * mean_i, 0.0)
  a = var_i / (var_i + float(eps_gray2))
  b = mean_i - a * mean_i
  out = offset + mean(a) * guide + mean(b)
  return refine.finish(out, gray, mask)


def bilateral(gray, mask=None, sigma_color_gray: float = 1.0,
              sigma_spatial_px: float = 1.5) -> np.ndarray:
  """Bilateral filter (Tomasi & Manduchi 1998), σ_c in gray levels, σ_s in pixels.

    ĥ_p = Σ_q w_pq h_q / Σ_q w_pq,  w_pq = m_q · exp(−|p − q|²/2σ_s² − (h_p − h_q)²/2σ_c²)
  over the (2R + 1)² window, R = ⌈3σ_s⌉, with mirrored borders; m_q the mask.
  Written out (about 50 ms for 256²) because scikit-image 0.26's
  denoise_bilateral shifts its output by about half a pixel (a linear ramp
  of slope s comes back lowered by ≈ 0.54·s), which alone costs several dB here.
  """
  gray, mask = refine.check_inputs(gray, mask)
  sigma_c, sigma_s = float(sigma_color_gray), float(sigma_spatial_px)
  if not (sigma_c > 0.0 and sigma_s > 0.0):
    raise ValueError(f"bilateral sigmas must be > 0, got {sigma_color_gray}, {sigma_spatial_px}")
  radius = max(1, int(math.ceil(3.0 * sigma_s)))
  valid = np.ones(gray.shape, bool) if mask is None else mask
  offset = float(np.mean(gray[valid]))
  height = np.where(valid, gray - offset, 0.0)
  pad = lambda x: np.pad(x, radius, mode="symmetric")
  height_pad, weight_pad = pad(height), pad(valid.astype(np.float64))
  rows, cols = gray.shape
  num = np.zeros(gray.shape)
  den = np.zeros(gray.shape)
  for dy in range(-radius, radius + 1):
    for dx in range(-radius, radius + 1):
      window = (slice(radius + dy, radius + dy + rows), slice(radius + dx, radius + dx + cols))
      neighbour = height_pad[window]
      w = weight_pad[window] * np.exp(-(dx * dx + dy * dy) / (2.0 * sigma_s * sigma_s)
                                      - np.square(neighbour - height) / (2.0 * sigma_c * sigma_c))
      num += w * neighbour
      den += w
  out = offset + num / np.maximum(den, 1e-300)
  return refine.finish(out, gray, mask)


def _tv(u, scale, weight_gray: float = 0.5, max_num_iter: int = 200):
  """Total-variation denoising (ROF, Chambolle's projection, scikit-image).

  ĥ = argmin_h  TV(h) + ‖h − h_g‖² / (2λ), λ = weight in gray levels (the
  objective is 1-homogeneous in TV and 2-homogeneous in the fidelity, so λ
  carries the units of h).
  """
  from skimage import restoration
  return restoration.denoise_tv_chambolle(
      u, weight=float(weight_gray) / scale, max_num_iter=int(max_num_iter), channel_axis=None)


def _nlm(u, scale, h_gray: float = 0.6, sigma_gray: float = QUANT_STD_GRAY,
         patch_size: int = 5, patch_distance: int = 6):
  """Non-local means (scikit-image, fast mode): weights exp(−max(d² − 2σ², 0) / h²).

  d² is the mean squared difference of patch_size² patches; the search window
  is (2·patch_distance + 1)²; h and σ in gray levels.
  """
  from skimage import restoration
  return restoration.denoise_nl_means(
      u, patch_size=int(patch_size), patch_distance=int(patch_distance),
      h=float(h_gray) / scale, sigma=float(sigma_gray) / scale, fast_mode=True,
      preserve_range=True, channel_axis=None)


def _wavelet(u, scale, sigma_gray: float = QUANT_STD_GRAY, wavelet: str = "sym4",
             wavelet_levels: int = 3, method: str = "BayesShrink", mode: str = "soft"):
  """Wavelet shrinkage (scikit-image): soft thresholds of the detail coefficients.

  σ is the noise level in gray levels (BayesShrink: per-subband threshold
  σ²/σ_x; VisuShrink: σ·sqrt(2 log n)). The number of levels is capped at
  what the image size allows.
  """
  import pywt
  from skimage import restoration
  levels = max(1, min(int(wavelet_levels), pywt.dwtn_max_level(u.shape, wavelet)))
  return restoration.denoise_wavelet(
      u, sigma=float(sigma_gray) / scale, wavelet=wavelet, mode=mode,
      wavelet_levels=levels, method=method, rescale_sigma=True,
      channel_axis=None)


def bm3d_available() -> bool:
  """Whether the optional `bm3d` package imports (``pip install gdc_jax[baselines]``)."""
  try:
    importlib.import_module("bm3d")
  except Exception:  # ImportError, or a broken binary dependency
    return False
  return True


def _bm3d(u, scale, sigma_gray: float = QUANT_STD_GRAY, profile: str = "np",
          stages: str = "all"):
  """BM3D (Dabov et al. 2007; `bm3d` package), σ in gray levels.

  stages 'all' runs hard thresholding then Wiener filtering; 'hard' only the
  first (about 15 % faster). About 3–4 s for 256² on one CPU core.
  """
  if not bm3d_available():
    raise RuntimeError("BM3D needs the optional `bm3d` package: pip install 'gdc_jax[baselines]'")
  import bm3d
  stage_arg = {"all": bm3d.BM3DStages.ALL_STAGES,
               "hard": bm3d.BM3DStages.HARD_THRESHOLDING}.get(stages)
  if stage_arg is None:
    raise ValueError(f"unknown BM3D stages {stages!r}; use 'all' or 'hard'")
  return bm3d.bm3d(u, sigma_psd=float(sigma_gray) / scale, profile=profile, stage_arg=stage_arg)


total_variation = _unit_filter(_tv)
nl_means = _unit_filter(_nlm)
wavelet = _unit_filter(_wavelet)
bm3d_denoise = _unit_filter(_bm3d)


def box_smoother(gray, mask=None, energy: str = "dirichlet", iterations: int = 300,
                 half_width_gray: float = refine.CELL_HALF_WIDTH_GRAY,
                 tv_eps_gray: float = 0.5) -> np.ndarray:
  """Smoothest surface inside the quantization cell (the classical answer to Eq. 1).

    ĥ = argmin E(h)  subject to  h_g − w ≤ h ≤ h_g + w  (valid pixels; w = ½),
  E one of :data:`BOX_ENERGIES` (see :func:`_energy_grad`): 'dirichlet'
  (membrane, Σ|∇h|², whose projected Jacobi step is h ← clip(h + ¼Δh)),
  'thin_plate' (Σ h_xx² + 2h_xy² + h_yy², zero on planes, keeps slopes
  through extrema and up to the borders) or 'tv' (Σ|∇h|,
  smoothed by ε). Solved by projected FISTA with restart for `iterations`
  steps; every iterate stays in the cell, so round(ĥ) = h_g always (up to
  ties at ±½). Invalid pixels keep h_g and cut their edges (free boundary).
  """
  return refine.cell_solve(gray, mask, energy=energy, iterations=iterations,
                     half_width_gray=half_width_gray, tv_eps_gray=tv_eps_gray)


def box_tv(gray, mask=None, iterations: int = 500, tv_eps_gray: float = 0.5,
           half_width_gray: float = refine.CELL_HALF_WIDTH_GRAY) -> np.ndarray:
  """:func:`box_smoother` with the ε-smoothed total-variation energy.

  For small ε this keeps terraces: the 8-bit staircase itself has the same
  total variation as the smooth ramp it came from, so TV alone cannot prefer
  the ramp. Larger ε (the default 0.5 gray) moves towards the Dirichlet energy.
  """
  return box_smoother(gray, mask, energy="tv", iterations=iterations,
                      half_width_gray=half_width_gray, tv_eps_gray=tv_eps_gray)


# --- registry, running and tuning ------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Baseline:
  """A classical method: `fn(gray, mask=None, **params)`, its defaults and tuning grid.

  `grid` maps parameter names to candidate values; :func:`tune` searches
  their Cartesian product, other parameters staying at `defaults`.
  `available` says whether the method can run here (BM3D needs `bm3d`).
  """
  name: str
  fn: BaselineFn
  defaults: dict[str, Any]
  grid: dict[str, tuple[Any, ...]]
  description: str
  available: Callable[[], bool] = lambda: True

  def param_grid(self) -> list[dict[str, Any]]:
    """The grid as a list of full parameter dicts (defaults overridden by grid values)."""
    keys = list(self.grid)
    return [{**self.defaults, **dict(zip(keys, values))}
            for values in itertools.product(*(self.grid[k] for k in keys))]


# Grids for JPEG'd 8-bit inputs (evaluation.tune_baselines(grids=...)): their errors are
# gray levels, not a rounding residual (|h − JPEG| at q60: median 0.68, 99th percentile 7
# levels, gdc_jax.core.jpeg), so the noise-level parameters reach well past the 8-bit grids'.
JPEG_GRIDS: dict[str, dict[str, tuple[Any, ...]]] = {
    "nlm": {"h_gray": (1.0, 2.0, 3.0, 5.0, 8.0), "patch_size": (5, 7)},
    "bm3d": {"sigma_gray": (0.6, 1.0, 1.5, 2.5, 4.0, 6.0, 8.0)},
    "gaussian": {"sigma_px": (0.5, 1.0, 1.5, 2.0, 3.0)},
    "tv": {"weight_gray": (0.5, 1.0, 2.0, 4.0)},
}

BASELINES: dict[str, Baseline] = {
    b.name: b for b in (
        Baseline("8bit", identity, {}, {}, "the 8-bit input, ĥ = h_g"),
        Baseline("gaussian", gaussian, {"sigma_px": 1.0},
                 {"sigma_px": (0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)}, "Gaussian smoothing"),
        Baseline("bilateral", bilateral, {"sigma_color_gray": 1.0, "sigma_spatial_px": 1.5},
                 {"sigma_color_gray": (0.5, 1.0, 2.0, 4.0), "sigma_spatial_px": (0.75, 1.5)},
                 "bilateral filter (numpy, mask-aware)"),
        Baseline("tv", total_variation, {"weight_gray": 0.5, "max_num_iter": 200},
                 {"weight_gray": (0.1, 0.25, 0.5, 1.0)},
                 "total variation, Chambolle (scikit-image)"),
        Baseline("nlm", nl_means,
                 {"h_gray": 0.6, "sigma_gray": QUANT_STD_GRAY, "patch_size": 5,
                  "patch_distance": 6},
                 {"h_gray": (0.15, 0.3, 0.6, 1.0, 2.0, 3.0), "patch_size": (3, 5, 7, 9)},
                 "non-local means, fast mode (scikit-image)"),
        Baseline("wavelet", wavelet,
                 {"sigma_gray": QUANT_STD_GRAY, "wavelet": "sym4", "wavelet_levels": 3,
                  "method": "BayesShrink", "mode": "soft"},
                 {"sigma_gray": (0.15, 0.29, 0.5, 1.0), "wavelet_levels": (2, 4)},
                 "wavelet shrinkage, BayesShrink (scikit-image)"),
        Baseline("guided", guided, {"radius_px": 2, "eps_gray2": 1.0},
                 {"radius_px": (1, 2, 4), "eps_gray2": (0.1, 1.0, 10.0, 100.0)},
                 "self-guided filter (He et al.), box filters"),
        Baseline("bm3d", bm3d_denoise,
                 {"sigma_gray": QUANT_STD_GRAY, "profile": "np", "stages": "all"},
                 {"sigma_gray": (0.15, 0.2, 0.29, 0.4, 0.6, 0.8, 1.1, 1.5)},
                 "BM3D (bm3d package)",
                 available=bm3d_available),
        Baseline("box", box_smoother,
                 {"energy": "dirichlet", "iterations": 300,
                  "half_width_gray": refine.CELL_HALF_WIDTH_GRAY, "tv_eps_gray": 0.5},
                 {}, "least Dirichlet energy Σ|∇h|² in the quantization cell (projected FISTA)"),
        Baseline("box_thin_plate", box_smoother,
                 {"energy": "thin_plate", "iterations": 1000,
                  "half_width_gray": refine.CELL_HALF_WIDTH_GRAY, "tv_eps_gray": 0.5},
                 {}, "least thin-plate energy Σ(Δh)² in the quantization cell (projected FISTA)"),
        Baseline("box_tv", box_tv,
                 {"iterations": 500, "tv_eps_gray": 0.5,
                  "half_width_gray": refine.CELL_HALF_WIDTH_GRAY},
                 {"tv_eps_gray": (0.1, 0.5, 2.0)},
                 "least total variation Σ|∇h|_ε in the quantization cell (projected FISTA)"),
    )
}


def get_baseline(name: str) -> Baseline:
  """The registered baseline `name`; ValueError listing the names otherwise."""
  try:
    return BASELINES[name]
  except KeyError:
    raise ValueError(f"unknown baseline {name!r}; known: {sorted(BASELINES)}") from None


def available_baselines() -> list[str]:
  """Names of the baselines that can run here, in registry order."""
  return [name for name, b in BASELINES.items() if b.available()]


def run_baseline(name: str, gray, mask=None, **params) -> np.ndarray:
  """Runs baseline `name` on `gray` [H, W] with its defaults overridden by `params`.

  Returns float32 [H, W] in gray levels. ValueError for an unknown name or
  parameter; RuntimeError if the method is not available here.
  """
  baseline = get_baseline(name)
  unknown = set(params) - set(baseline.defaults)
  if unknown:
    raise ValueError(f"unknown parameter(s) {sorted(unknown)} for baseline {name!r}; "
                     f"known: {sorted(baseline.defaults)}")
  if not baseline.available():
    raise RuntimeError(f"baseline {name!r} is not available here ({baseline.description})")
  return baseline.fn(gray, mask, **{**baseline.defaults, **params})


# metric name -> (fn(estimate, truth, mask) -> float, higher is better)
METRICS: dict[str, tuple[Callable[..., float], bool]] = {
    "psnr": (metrics.psnr, True),
    "mse": (metrics.mse, False),
    "normal": (lambda e, t, m: metrics.normal_errors(e, t, m)["capped_mean_deg"], False),
    "mean_normal": (lambda e, t, m: metrics.normal_errors(e, t, m)["mean_deg"], False),
    "max_normal": (lambda e, t, m: metrics.normal_errors(e, t, m)["max_deg"], False),
}


def tune(name: str, pairs: Sequence[tuple[Any, Any, Any]], metric: str = "psnr",
         grid: dict[str, Sequence[Any]] | None = None
         ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
  """Grid search of a baseline's parameters on VALIDATION pairs (never test images).

  Args:
    name: a registered baseline.
    pairs: (gray, truth, mask) triples, [H, W] each, mask may be None.
    metric: a key of :data:`METRICS`: 'psnr' (dB, maximized), 'mse',
      'normal' (capped mean angle of Eq. 9, degrees), 'mean_normal',
      'max_normal' (minimized). The score is the mean over pairs.
    grid: optional override of the baseline's grid (parameter → values).

  Returns:
    best_params: the full parameter dict with the best mean score (the first
      on ties; the defaults for a baseline without a grid),
    table: one row per grid point, in grid order:
      {"params": dict, "score": mean, "scores": per-pair list, "metric": name}.
  """
  baseline = get_baseline(name)
  if metric not in METRICS:
    raise ValueError(f"unknown metric {metric!r}; use one of {sorted(METRICS)}")
  if not pairs:
    raise ValueError("tune needs at least one (gray, truth, mask) validation pair")
  score_fn, higher_better = METRICS[metric]
  if grid is not None:
    unknown = set(grid) - set(baseline.defaults)
    if unknown:
      raise ValueError(f"unknown parameter(s) {sorted(unknown)} in grid for {name!r}")
    baseline = dataclasses.replace(baseline, grid={k: tuple(v) for k, v in grid.items()})
  table = []
  for params in baseline.param_grid():
    scores = [float(score_fn(run_baseline(name, gray, mask, **params), truth, mask))
              for gray, truth, mask in pairs]
    table.append({"params": params, "score": float(np.mean(scores)), "scores": scores,
                  "metric": metric})
  sign = 1.0 if higher_better else -1.0
  best = max(range(len(table)), key=lambda i: (sign * table[i]["score"], -i))
  return dict(table[best]["params"]), table
