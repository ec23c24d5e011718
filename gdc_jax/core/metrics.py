"""Evaluation metrics: PSNR and the normal-angle errors of Eq. 8–9, and their aggregation.

Heights are single images [H, W] in gray levels; masks are [H, W] bool
(True = valid). Functions return Python floats / dicts of floats;
:func:`aggregate` turns per-image rows into the metrics of a set (training's
validation and the test reports both call it).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import jax.numpy as jnp

from gdc_jax.core import geometry
from gdc_jax.core import quantize

BAD_ANGLE_DEG = 10.0
BAD_FACE_PENALTY_DEG = 90.0


def check_single_maps(estimate, truth, mask=None, min_side: int = 1) -> None:
  """Raises a ValueError unless estimate, truth (and mask) are one [H, W] map each, of one shape."""
  arrays = {"estimate": np.shape(estimate), "truth": np.shape(truth)}
  if mask is not None:
    arrays["mask"] = np.shape(mask)
  for name, shape in arrays.items():
    if len(shape) != 2 or min(shape) < min_side:
      hint = "; metrics take one map at a time (loop over a batch, squeeze a channel)" \
          if len(shape) > 2 else ""
      raise ValueError(f"metrics: {name} must be one [H, W] map with sides >= {min_side}, got "
                       f"shape {shape}{hint}")
  if len(set(arrays.values())) > 1:
    raise ValueError(f"metrics: shapes differ: {arrays}")


def mse(estimate, truth, mask=None) -> float:
  """Mean squared error over valid pixels (gray levels²)."""
  check_single_maps(estimate, truth, mask)
  err = np.square(np.asarray(estimate, np.float64) - np.asarray(truth, np.float64))
  if mask is not None:
    mask = np.asarray(mask, bool)
    if not mask.any():
      raise ValueError("mask has no valid pixel")
    err = err[mask]
  return float(np.mean(err))


def psnr(estimate, truth, mask=None, peak: float = quantize.MAX_LEVEL_8BIT) -> float:
  """PSNR = 10·log10(peak² / MSE) in dB, peak 255 on gray-level heights.

  Plain 8-bit rounding of a smooth surface gives MSE 1/12 and
  10·log10(255² · 12) ≈ 58.92 dB. Identical inputs give +inf.
  """
  m = mse(estimate, truth, mask)
  return float("inf") if m == 0.0 else float(10.0 * np.log10(peak * peak / m))


def face_angles_deg(estimate, truth, z_scale: float = 1.0):
  """Angle between truth and estimate normals of every mesh face, [H−1, W−1, 2] degrees.

  Both heights become the same-topology triangle mesh of
  :func:`geometry.heightfield_mesh`; the angle is atan2(‖n_t × n_e‖, n_t·n_e),
  which stays accurate for small angles (arccos does not).
  """
  nt = geometry.face_grid_normals(jnp.asarray(truth, jnp.float32), z_scale)
  ne = geometry.face_grid_normals(jnp.asarray(estimate, jnp.float32), z_scale)
  cross = jnp.linalg.norm(jnp.cross(nt, ne), axis=-1)
  dot = jnp.sum(nt * ne, axis=-1)
  return jnp.degrees(jnp.arctan2(cross, dot))


def normal_errors(estimate, truth, mask=None, z_scale: float = 1.0,
                  bad_angle_deg: float = BAD_ANGLE_DEG) -> dict[str, float]:
  """Normal-angle errors of Eq. 8–9 over the faces with three valid vertices.

  Returns:
    capped_mean_deg: the paper's mean, a face counting as its angle θ if
      θ < 10° and as 90° otherwise (Eq. 9),
    mean_deg: the plain mean of θ,
    max_deg: the largest θ,
    bad_percent: percentage of faces with θ ≥ 10° ("bad points").
  """
  check_single_maps(estimate, truth, mask, min_side=2)
  angles = np.asarray(face_angles_deg(estimate, truth, z_scale), np.float64)
  if mask is not None:
    valid = np.asarray(geometry.face_grid_mask(np.asarray(mask, bool)))
    angles = angles[valid]
  angles = angles.reshape(-1)
  if angles.size == 0:
    raise ValueError("no valid face to measure normal errors on")
  bad = angles >= bad_angle_deg
  capped = np.where(bad, BAD_FACE_PENALTY_DEG, angles)
  return {
      "capped_mean_deg": float(capped.mean()),
      "mean_deg": float(angles.mean()),
      "max_deg": float(angles.max()),
      "bad_percent": float(100.0 * bad.mean()),
  }


def evaluate_pair(estimate, truth, mask=None, z_scale: float = 1.0) -> dict[str, float]:
  """PSNR and normal errors of one restored map against its truth."""
  out = {"psnr_db": psnr(estimate, truth, mask)}
  out.update(normal_errors(estimate, truth, mask, z_scale))
  return out


# ----------------------------------------------------------------------------
# Sets of images


def finite_or_none(value) -> float | None:
  """`value` as a float, or None where it is NaN or ±inf (JSON has no such numbers: null)."""
  if value is None:
    return None
  value = float(value)
  return value if math.isfinite(value) else None


# The highest PSNR a set's average counts, dB: an error below one float32 step of heights near
# 255 (2^-16 gray levels) is not measurable, so an exact image counts at 20·log10(255 / 2^-16).
PSNR_CEILING_DB = 20.0 * math.log10(quantize.MAX_LEVEL_8BIT / 2.0**-16)  # ≈ 144.5 dB


def aggregate(per_image: Sequence[Mapping[str, float]],
              keys: Sequence[str] | None = None) -> dict[str, float | None]:
  """The metrics of a set of images from one row per image (:func:`evaluate_pair`'s, or more).

  Every image counts once, whatever its number of valid pixels: the mean
  (1/N)·Σ_i x_i, as the paper's 'Avg' rows (Tables 1–2; for max_deg the mean
  of the per-image maxima), so our tables read like the paper's. Keys ending
  in '_db' (per-image PSNRs) are first capped at PSNR_CEILING_DB:

    PSNR_set = (1/N)·Σ_i min(PSNR_i, PSNR_CEILING_DB)

  An exact image (a flat crop, an input already right) has PSNR +inf, which
  would make the mean +inf and a gain over the input −inf whatever the other
  images do; capped, it counts as an error of one float32 step, the finest
  one the heights can hold. No test image of a real surface reaches the cap.

  Args:
    per_image: rows with the same numeric `keys` (other entries ignored).
    keys: the keys to aggregate; default: every key of the first row.

  Returns:
    key → value; None where the value is not finite (NaN in a row), which
    JSON writes as null.
  """
  if not per_image:
    raise ValueError("aggregate: no image")
  keys = list(per_image[0] if keys is None else keys)
  out = {}
  for key in keys:
    values = [row[key] for row in per_image]
    values = np.asarray(values, np.float64)
    if key.endswith("_db"):
      values = np.minimum(values, PSNR_CEILING_DB)
    out[key] = finite_or_none(np.mean(values))
  return out
