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
test images) by grid search over that grid with :mod:`gdc_jax.metrics`.

The box-constrained smoother is not among the paper's comparators; it is the
classical answer to Eq. 1: the smoothest surface inside the quantization cell
h_g − ½ ≤ ĥ ≤ h_g + ½.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import itertools
import math
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from gdc_jax import metrics

QUANT_STD_GRAY = 1.0 / math.sqrt(12.0)  # std of uniform [−0.5, 0.5]: 0.2887
CELL_HALF_WIDTH_GRAY = 0.5
UNIT_SCALE_GRAY = 255.0  # S >= 255 gray levels per library intensity unit

BaselineFn = Callable[..., np.ndarray]


# --- input handling -------------------------------------------------------------


def check_inputs(gray, mask=None) -> tuple[np.ndarray, np.ndarray | None]:
  """Validates a height map and mask; returns (float64 [H, W], bool [H, W] or None).

  Raises ValueError for a map that is not 2-D or is empty, a mask of another
  shape, a mask without a valid pixel, or non-finite heights at valid pixels
  (non-finite values at invalid pixels are allowed: "no data").
  """
  gray = np.asarray(gray)
  if gray.ndim != 2:
    raise ValueError(f"gray must be a 2-D [H, W] height map, got shape {gray.shape}")
  if gray.size == 0:
    raise ValueError(f"gray is empty, shape {gray.shape}")
  if not (np.issubdtype(gray.dtype, np.floating) or np.issubdtype(gray.dtype, np.integer)):
    raise ValueError(f"gray must hold numbers, got dtype {gray.dtype}")
  gray = gray.astype(np.float64)
  if mask is not None:
    mask = np.asarray(mask)
    if mask.shape != gray.shape:
      raise ValueError(f"mask shape {mask.shape} does not match gray shape {gray.shape}")
    mask = mask.astype(bool)
    if not mask.any():
      raise ValueError("mask has no valid pixel")
    if mask.all():
      mask = None
  bad = ~np.isfinite(gray)
  if mask is not None:
    bad &= mask
  if bad.any():
    raise ValueError(f"gray has {int(bad.sum())} non-finite value(s) at valid pixels "
                     "(NaN/inf); mark them invalid with mask")
  return gray, mask


def fill_invalid(gray: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
  """Copies to every invalid pixel the value of its nearest valid pixel (Euclidean)."""
  if mask is None:
    return gray
  _, (rows, cols) = ndimage.distance_transform_edt(~mask, return_indices=True)
  return gray[rows, cols]


def _finish(restored: np.ndarray, gray: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
  """Puts the input back at invalid pixels; float32 out."""
  if mask is not None:
    restored = np.where(mask, restored, gray)
  return np.asarray(restored, np.float32)


def _to_unit(height: np.ndarray) -> tuple[np.ndarray, float, float]:
  """u = (h − lo)/S in [0, 1], S = max(255, range); returns (u, lo, S)."""
  lo = float(height.min())
  scale = max(UNIT_SCALE_GRAY, float(height.max()) - lo)
  return (height - lo) / scale, lo, scale


def _unit_filter(apply: Callable[[np.ndarray, float], np.ndarray]) -> BaselineFn:
  """Wraps `apply(u, scale) -> u'`, a filter on unit-range images, into a baseline."""

  def fn(gray, mask=None, **params):
    gray, mask = check_inputs(gray, mask)
    u, lo, scale = _to_unit(fill_invalid(gray, mask))
    out = lo + scale * np.asarray(apply(u, scale, **params), np.float64)
    return _finish(out, gray, mask)

  functools.update_wrapper(fn, apply)
  return fn


# --- identity -------------------------------------------------------------------


def identity(gray, mask=None) -> np.ndarray:
  """The 8-bit input itself, ĥ = h_g (the row every table compares against)."""
  gray, mask = check_inputs(gray, mask)
  return _finish(gray, gray, mask)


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
  gray, mask = check_inputs(gray, mask)
  filt = functools.partial(ndimage.gaussian_filter, sigma=float(sigma_px), mode="reflect")
  offset = float(np.mean(gray if mask is None else gray[mask]))
  out = offset + _masked_mean_filter(filt, gray - offset, mask)
  return _finish(out, gray, mask)


def guided(gray, mask=None, radius_px: int = 2, eps_gray2: float = 0.1) -> np.ndarray:
  """Self-guided filter of He, Sun & Tang (2013), guide I = input p = h_g.

  With f the (2r+1)² box mean:
    a = var_f(I) / (var_f(I) + ε),  b = f(I) − a·f(I),  ĥ = f(a)·I + f(b),
  var_f(I) = f(I²) − f(I)². ε is in gray levels²: regions whose local variance
  is well below ε are smoothed, steps well above it are kept.
  With a mask every box mean is over valid pixels only.
  """
  gray, mask = check_inputs(gray, mask)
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
  return _finish(out, gray, mask)


def bilateral(gray, mask=None, sigma_color_gray: float = 1.0,
              sigma_spatial_px: float = 1.5) -> np.ndarray:
  """Bilateral filter (Tomasi & Manduchi 1998), σ_c in gray levels, σ_s in pixels.

    ĥ_p = Σ_q w_pq h_q / Σ_q w_pq,  w_pq = m_q · exp(−|p − q|²/2σ_s² − (h_p − h_q)²/2σ_c²)
  over the (2R + 1)² window, R = ⌈3σ_s⌉, with mirrored borders; m_q the mask.
  Written out (about 50 ms for 256²) because scikit-image 0.26's
  denoise_bilateral shifts its output by about half a pixel (a linear ramp
  of slope s comes back lowered by ≈ 0.54·s), which alone costs several dB here.
  """
  gray, mask = check_inputs(gray, mask)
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
  return _finish(out, gray, mask)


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


# --- box-constrained smoother -----------------------------------------------------
#
# The unknown is the residual r = ĥ − h_g, kept in the cell [−½, ½] (0 at
# invalid pixels). Differences of h_g are exact integers, so D ĥ = D h_g + D r
# is formed without the float32 rounding of h_g + r at heights near 255.
#
# D is the masked forward difference: edge (p, q) between 4-neighbours counts
# only if both pixels are valid, which gives a free (Neumann) boundary at the
# image border and around invalid pixels. ‖D‖² ≤ 8.

BOX_ENERGIES = ("dirichlet", "thin_plate", "tv")


def _diff(r, weight_x, weight_y):
  """Masked forward differences, each padded to [H, W] (zero on the last column/row)."""
  dx = jnp.pad((r[:, 1:] - r[:, :-1]) * weight_x, ((0, 0), (0, 1)))
  dy = jnp.pad((r[1:, :] - r[:-1, :]) * weight_y, ((0, 1), (0, 0)))
  return dx, dy


def _diff_t(px, py, weight_x, weight_y):
  """Adjoint Dᵀ of :func:`_diff`: (Dᵀp)_p = Σ_edges ±p_e (minus the divergence)."""
  px = px[:, :-1] * weight_x
  py = py[:-1, :] * weight_y
  gx = jnp.pad(px, ((0, 0), (1, 0))) - jnp.pad(px, ((0, 0), (0, 1)))
  gy = jnp.pad(py, ((1, 0), (0, 0))) - jnp.pad(py, ((0, 1), (0, 0)))
  return gx + gy


def _second(r, weights):
  """Masked second differences (h_xx [H, W−2], h_yy [H−2, W], √2·h_xy [H−1, W−1]).

  h_xx = h[i, j−1] − 2h[i, j] + h[i, j+1], h_yy likewise, h_xy =
  h[i+1, j+1] − h[i+1, j] − h[i, j+1] + h[i, j]; each counts only where all
  the pixels it reads are valid (weights [w_xx, w_yy, w_xy]).
  """
  w_xx, w_yy, w_xy = weights
  xx = (r[:, :-2] - 2.0 * r[:, 1:-1] + r[:, 2:]) * w_xx
  yy = (r[:-2, :] - 2.0 * r[1:-1, :] + r[2:, :]) * w_yy
  xy = (r[1:, 1:] - r[1:, :-1] - r[:-1, 1:] + r[:-1, :-1]) * (math.sqrt(2.0) * w_xy)
  return xx, yy, xy


def _second_t(xx, yy, xy, weights):
  """Adjoint of :func:`_second`, back to [H, W]."""
  w_xx, w_yy, w_xy = weights
  xx, yy, xy = xx * w_xx, yy * w_yy, xy * (math.sqrt(2.0) * w_xy)
  pad = jnp.pad
  g = pad(xx, ((0, 0), (0, 2))) - 2.0 * pad(xx, ((0, 0), (1, 1))) + pad(xx, ((0, 0), (2, 0)))
  g += pad(yy, ((0, 2), (0, 0))) - 2.0 * pad(yy, ((1, 1), (0, 0))) + pad(yy, ((2, 0), (0, 0)))
  g += (pad(xy, ((1, 0), (1, 0))) - pad(xy, ((1, 0), (0, 1)))
        - pad(xy, ((0, 1), (1, 0))) + pad(xy, ((0, 1), (0, 1))))
  return g


def _energy_grad(energy: str, tv_eps_gray: float):
  """Gradient of E at ĥ = h_g + r, with its Lipschitz bound L.

    dirichlet:   E = ½ ‖D ĥ‖² = ½ Σ|∇ĥ|²                   ∇E = DᵀD ĥ = −Δĥ,   L = 8
    thin_plate:  E = ½ Σ ĥ_xx² + 2 ĥ_xy² + ĥ_yy²           ∇E = SᵀS ĥ,         L = 64
    tv:          E = Σ_p sqrt(|Dĥ|_p² + ε²)                ∇E = Dᵀ(Dĥ/sqrt(·)), L = 8/ε
  with D the masked forward differences and S the masked second differences
  of :func:`_second`. The thin-plate energy vanishes exactly on planes, so a
  quantized plane is recovered; the Dirichlet energy with its free boundary
  flattens slopes where the cell lets it (near borders, at extrema).
  `ops` holds the exact differences of h_g and the weights.
  """

  def grad(r, ops):
    if energy == "thin_plate":
      xx, yy, xy = _second(r, ops["w2"])
      xx0, yy0, xy0 = ops["d2"]
      return _second_t(xx + xx0, yy + yy0, xy + xy0, ops["w2"])
    weight_x, weight_y = ops["w1"]
    dx, dy = _diff(r, weight_x, weight_y)
    dx0, dy0 = ops["d1"]
    dx, dy = dx + dx0, dy + dy0
    if energy == "dirichlet":
      return _diff_t(dx, dy, weight_x, weight_y)
    norm = jnp.sqrt(dx * dx + dy * dy + tv_eps_gray * tv_eps_gray)
    return _diff_t(dx / norm, dy / norm, weight_x, weight_y)

  lipschitz = {"dirichlet": 8.0, "thin_plate": 64.0}.get(energy, 8.0 / max(tv_eps_gray, 1e-6))
  return grad, lipschitz


def _box_operators(base: np.ndarray, valid: np.ndarray, energy: str) -> dict:
  """Weights and exact (float64, then float32) differences of h_g for :func:`_box_solve`."""
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  v = valid
  if energy == "thin_plate":
    weights = ((v[:, :-2] & v[:, 1:-1] & v[:, 2:]).astype(np.float64),
               (v[:-2, :] & v[1:-1, :] & v[2:, :]).astype(np.float64),
               (v[1:, 1:] & v[1:, :-1] & v[:-1, 1:] & v[:-1, :-1]).astype(np.float64))
    diffs = _second(base, weights)
    return {"w2": tuple(map(f32, weights)), "d2": tuple(f32(np.asarray(d)) for d in diffs)}
  weight_x = (v[:, 1:] & v[:, :-1]).astype(np.float64)
  weight_y = (v[1:, :] & v[:-1, :]).astype(np.float64)
  dx0 = np.pad((base[:, 1:] - base[:, :-1]) * weight_x, ((0, 0), (0, 1)))
  dy0 = np.pad((base[1:, :] - base[:-1, :]) * weight_y, ((0, 1), (0, 0)))
  return {"w1": (f32(weight_x), f32(weight_y)), "d1": (f32(dx0), f32(dy0))}


@functools.partial(jax.jit, static_argnames=("energy", "iterations", "tv_eps_gray"))
def _box_solve(lower, upper, ops, *, energy: str, iterations: int, tv_eps_gray: float,
               start=None, data_weight=0.0):
  """Projected FISTA with adaptive restart on r ∈ [lower, upper] (float32 [H, W]).

  Minimizes F(r) = E(h_g + r) + (λ/2)‖r − r₀‖² with r₀ = `start` (0: the
  input) and λ = `data_weight` (0: the smoother alone), from r = r₀:
  y_k → r_{k+1} = clip(y_k − ∇F(y_k)/(L + λ), lower, upper);
  t_{k+1} = (1 + sqrt(1 + 4 t_k²))/2, y_{k+1} = r_{k+1} + (t_k − 1)/t_{k+1} · (r_{k+1} − r_k),
  momentum reset (t = 1, y = r) whenever ⟨y_k − r_{k+1}, r_{k+1} − r_k⟩ > 0
  (O'Donoghue & Candès 2015).
  """
  grad, lipschitz = _energy_grad(energy, tv_eps_gray)
  r0 = jnp.zeros_like(lower) if start is None else jnp.clip(start, lower, upper)
  step = 1.0 / (lipschitz + data_weight)

  def body(_, state):
    r, y, t = state
    r_new = jnp.clip(y - step * (grad(y, ops) + data_weight * (y - r0)), lower, upper)
    restart = jnp.vdot(y - r_new, r_new - r) > 0.0
    t_new = jnp.where(restart, 1.0, 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * t * t)))
    momentum = jnp.where(restart, 0.0, (t - 1.0) / t_new)
    y_new = r_new + momentum * (r_new - r)
    return r_new, y_new, t_new

  r, _, _ = jax.lax.fori_loop(0, iterations, body, (r0, r0, jnp.float32(1.0)))
  return r


def _cell_solve(gray, mask, *, energy: str, iterations: int, half_width_gray: float,
                tv_eps_gray: float, restored=None, weight: float = 0.0) -> np.ndarray:
  """argmin E(h) + (λ/2)‖h − ĥ₀‖² in the cell |h − h_g| ≤ w (:func:`_box_solve`), from ĥ₀.

  ĥ₀ = `restored` (None: h_g itself), λ = `weight`; the checks and the
  masking of :func:`box_smoother` and :func:`box_refine`. float32 [H, W] out.
  """
  gray, mask = check_inputs(gray, mask)
  if energy not in BOX_ENERGIES:
    raise ValueError(f"unknown box energy {energy!r}; use one of {BOX_ENERGIES}")
  if int(iterations) < 0:
    raise ValueError(f"iterations must be >= 0, got {iterations}")
  if not 0.0 <= half_width_gray:
    raise ValueError(f"half_width_gray must be >= 0, got {half_width_gray}")
  if energy == "tv" and not tv_eps_gray > 0.0:
    raise ValueError(f"tv_eps_gray must be > 0, got {tv_eps_gray}")
  if not float(weight) >= 0.0:
    raise ValueError(f"weight must be >= 0, got {weight}")
  valid = np.ones(gray.shape, bool) if mask is None else mask
  base = np.where(valid, gray, 0.0)
  bound = jnp.asarray(np.where(valid, float(half_width_gray), 0.0), jnp.float32)
  start = None
  if restored is not None:
    restored = np.asarray(restored, np.float64)
    if restored.shape != gray.shape:
      raise ValueError(f"restored has shape {restored.shape}, gray {gray.shape}")
    start = jnp.asarray(np.where(valid, restored - base, 0.0), jnp.float32)
  residual = _box_solve(-bound, bound, _box_operators(base, valid, energy), energy=energy,
                        iterations=int(iterations), tv_eps_gray=float(tv_eps_gray), start=start,
                        data_weight=jnp.float32(weight))
  return _finish(base + np.asarray(residual, np.float64), gray, mask)


def box_smoother(gray, mask=None, energy: str = "dirichlet", iterations: int = 300,
                 half_width_gray: float = CELL_HALF_WIDTH_GRAY,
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
  return _cell_solve(gray, mask, energy=energy, iterations=iterations,
                     half_width_gray=half_width_gray, tv_eps_gray=tv_eps_gray)


def box_refine(restored, gray, mask=None, weight: float = 0.1, energy: str = "thin_plate",
               iterations: int = 500, half_width_gray: float = CELL_HALF_WIDTH_GRAY) -> np.ndarray:
  """A restored surface ĥ₀ smoothed inside the quantization cell, kept near itself.

    ĥ = argmin E(h) + (λ/2)‖h − ĥ₀‖²  subject to  h_g − w ≤ h ≤ h_g + w,
  E one of :data:`BOX_ENERGIES` (default 'thin_plate', zero on planes),
  λ = `weight` (per squared gray level; λ → ∞ keeps ĥ₀, λ = 0 is
  :func:`box_smoother` started from ĥ₀). Solved as box_smoother is, from
  ĥ₀ clipped into the cell, so round(ĥ) = h_g still holds. Used after the
  network at low bit depths (gdc_jax.refine_weight): a 4-bit terrace on a
  256² relief is 16 times wider than an 8-bit one, wider than the network's
  receptive field, and the smoother bends the flats that the network leaves.
  """
  return _cell_solve(gray, mask, energy=energy, iterations=iterations,
                     half_width_gray=half_width_gray, tv_eps_gray=0.5, restored=restored,
                     weight=weight)


def box_tv(gray, mask=None, iterations: int = 500, tv_eps_gray: float = 0.5,
           half_width_gray: float = CELL_HALF_WIDTH_GRAY) -> np.ndarray:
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
# levels, gdc_jax.jpeg), so the noise-level parameters reach well past the 8-bit grids'.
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
                 {"sigma_px": (0.5, 0.75, 1.0, 1.5, 2.0)}, "Gaussian smoothing"),
        Baseline("bilateral", bilateral, {"sigma_color_gray": 1.0, "sigma_spatial_px": 1.5},
                 {"sigma_color_gray": (0.5, 1.0, 2.0, 4.0), "sigma_spatial_px": (0.75, 1.5)},
                 "bilateral filter (numpy, mask-aware)"),
        Baseline("tv", total_variation, {"weight_gray": 0.5, "max_num_iter": 200},
                 {"weight_gray": (0.1, 0.25, 0.5, 1.0)},
                 "total variation, Chambolle (scikit-image)"),
        Baseline("nlm", nl_means,
                 {"h_gray": 0.6, "sigma_gray": QUANT_STD_GRAY, "patch_size": 5,
                  "patch_distance": 6},
                 {"h_gray": (0.3, 0.6, 1.0, 2.0), "patch_size": (5, 7)},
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
                 {"sigma_gray": (0.2, 0.29, 0.4, 0.6)}, "BM3D (bm3d package)",
                 available=bm3d_available),
        Baseline("box", box_smoother,
                 {"energy": "dirichlet", "iterations": 300,
                  "half_width_gray": CELL_HALF_WIDTH_GRAY, "tv_eps_gray": 0.5},
                 {}, "least Dirichlet energy Σ|∇h|² in the quantization cell (projected FISTA)"),
        Baseline("box_thin_plate", box_smoother,
                 {"energy": "thin_plate", "iterations": 1000,
                  "half_width_gray": CELL_HALF_WIDTH_GRAY, "tv_eps_gray": 0.5},
                 {}, "least thin-plate energy Σ(Δh)² in the quantization cell (projected FISTA)"),
        Baseline("box_tv", box_tv,
                 {"iterations": 500, "tv_eps_gray": 0.5,
                  "half_width_gray": CELL_HALF_WIDTH_GRAY},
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
