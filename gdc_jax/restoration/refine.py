"""Refinement inside the quantization cell: the smoothest surface that rounds back to the input.

    ĥ = argmin E(h) + (λ/2)‖h − ĥ₀‖²  subject to  h_g − w ≤ h ≤ h_g + w

E one of :data:`BOX_ENERGIES` (Dirichlet, thin-plate, smoothed TV), solved by
projected FISTA with restart (:func:`cell_solve`); every iterate stays in the
cell, so round(ĥ) = h_g. With ĥ₀ the network's output and λ > 0 it is the
refinement after the network at low bit depths (:func:`box_refine`, called
by gdc_jax.restoration.pipeline); with λ = 0 from h_g it is the classical
box-constrained smoother (gdc_jax.evaluation.baselines.box_smoother).

:func:`check_inputs` is the validation of a height map and mask that every
cell method and baseline shares.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

CELL_HALF_WIDTH_GRAY = 0.5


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


def finish(restored: np.ndarray, gray: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
  """Puts the input back at invalid pixels; float32 out."""
  if mask is not None:
    restored = np.where(mask, restored, gray)
  return np.asarray(restored, np.float32)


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


def cell_solve(gray, mask, *, energy: str, iterations: int, half_width_gray: float,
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
  return finish(base + np.asarray(residual, np.float64), gray, mask)


def box_refine(restored, gray, mask=None, weight: float = 0.1, energy: str = "thin_plate",
               iterations: int = 500, half_width_gray: float = CELL_HALF_WIDTH_GRAY) -> np.ndarray:
  """A restored surface ĥ₀ smoothed inside the quantization cell, kept near itself.

    ĥ = argmin E(h) + (λ/2)‖h − ĥ₀‖²  subject to  h_g − w ≤ h ≤ h_g + w,
  E one of :data:`BOX_ENERGIES` (default 'thin_plate', zero on planes),
  λ = `weight` (per squared gray level; λ → ∞ keeps ĥ₀, λ = 0 is
  :func:`box_smoother` started from ĥ₀). Solved as box_smoother is, from
  ĥ₀ clipped into the cell, so round(ĥ) = h_g still holds. Used after the
  network at low bit depths (gdc_jax.restoration.pipeline, λ from the model's refine.json): a 4-bit terrace on a
  256² relief is 16 times wider than an 8-bit one, wider than the network's
  receptive field, and the smoother bends the flats that the network leaves.
  """
  return cell_solve(gray, mask, energy=energy, iterations=iterations,
                     half_width_gray=half_width_gray, tv_eps_gray=0.5, restored=restored,
                     weight=weight)
