"""Bas-relief height maps from normal images, gradient-domain style (Ji, Ma & Sun 2014).

Pipeline (pixel spacing 1, heights in pixel units until the final scaling):

1. Gradients from camera-space normals n = (n_x, n_y, n_z) (x right, y down,
   z to the viewer, the frame of gdc_jax.core.geometry, Eq. 3 of the GDCNet paper):

     p = ∂h/∂x = −n_x / n_z,   q = ∂h/∂y = −n_y / n_z,

   with n_z clamped to ≥ `min_nz` (|g| ≤ √(1 − m²)/m) so that grazing normals
   give large but finite slopes.
2. Suppression: the gradient of an edge between two pixels (a staggered grid:
   g^x[i, j] between (i, j) and (i, j+1), g^y[i, j] between (i, j) and
   (i+1, j)) is set to 0 when either pixel is background (silhouettes) or
   when the depth step disagrees with the normal of either end pixel
   (depth discontinuities, one object or part in front of another):

     |Δh_depth − g_a| > τ_abs + τ_rel·|g_a|  or the same with g_b,
     Δh_depth = −Δdepth / pixel_size,

   g_a, g_b being the two pixels' raw gradient components along the edge
   (testing both ends catches a steep silhouette over a flatter surface).
3. Compression of the magnitude (Weyrich et al. 2007's attenuation, as used
   by Ji et al.):

     g ← g · C(|g|) / |g|,   C(x) = ln(1 + αx) / α,

   so small slopes pass (C(x) ≈ x) and large ones are squashed
   logarithmically; C decreases in α pointwise, α = 0 is the identity.
   Optional detail boost (our choice, in the spirit of Ji et al.'s detail
   enhancement): with G_σ a masked Gaussian of the compressed field,
   g ← G_σ g + (1 + β)(g − G_σ g).
4. Height: least squares over the edges, min_h Σ (h_b − h_a − g_ab)² + μ Σ h²,
   i.e. the (screened) Poisson equation (L − μ) h = div g with Neumann
   boundary (L the 5-point Laplacian with reflected borders, div the
   staggered divergence). L is diagonal in the DCT-II basis:

     ĥ[k, l] = DCT(div g)[k, l] / (λ_k + λ_l − μ),  λ_k = 2 cos(π k / N) − 2,

   the (0, 0) term set to 0 when μ = 0. Exact for an integrable field.
5. Range: h ← h − median(h on background); background set to 0; heights
   below the background clipped to 0; scaled so that max h = `top_level`
   (255): the relief spans the gray-level range [0, 255].

Where we follow the 2014 paper: normals → gradients, silhouette and
discontinuity suppression, nonlinear compression of large gradients,
Poisson reconstruction, range fitting. Where we chose: the exact
attenuation C (Weyrich's logarithm, as the issue specifies), the depth-test
thresholds (the paper marks discontinuities on the normal image), the DCT
solver over the whole frame instead of a masked solve (background gradients
are 0, so the background comes out nearly flat; step 5 pins it to 0), the
optional screening term and the detail boost.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import scipy.fft
import scipy.ndimage

from gdc_jax import errors
from gdc_jax.core import quantize


@dataclasses.dataclass(frozen=True)
class ReliefParams:
  """Compressor parameters (recorded with every sample).

  Attributes:
    alpha: compression strength α ≥ 0 of C(x) = ln(1 + αx)/α (slopes in pixel units; 0: none).
    detail_boost: β ≥ 0; 0 disables the detail boost.
    detail_sigma_px: σ of the Gaussian separating base and detail gradients.
    screen_weight: μ ≥ 0 of the screened Poisson term (0: plain Poisson).
    min_nz: clamp for n_z before dividing.
    depth_jump_px: τ_abs of the discontinuity test, pixels.
    depth_jump_rel: τ_rel of the discontinuity test.
    mask_threshold: pixels with coverage ≥ this are relief (object) pixels.
    top_level: the height of the highest relief point, gray levels.
  """
  alpha: float = 4.0
  detail_boost: float = 0.0
  detail_sigma_px: float = 4.0
  screen_weight: float = 0.0
  min_nz: float = 0.05
  depth_jump_px: float = 2.0
  depth_jump_rel: float = 0.5
  mask_threshold: float = 0.5
  top_level: float = quantize.MAX_LEVEL_8BIT

  # (low, high, low is open) of each field: finite numbers in these ranges only.
  RANGES = {"alpha": (0.0, None, False), "detail_boost": (0.0, None, False),
            "detail_sigma_px": (0.0, None, True), "screen_weight": (0.0, None, False),
            "min_nz": (0.0, 1.0, True), "depth_jump_px": (0.0, None, False),
            "depth_jump_rel": (0.0, None, False), "mask_threshold": (0.0, 1.0, True),
            "top_level": (0.0, quantize.MAX_LEVEL_8BIT, True)}

  def __post_init__(self):
    for field, (low, high, low_open) in self.RANGES.items():
      value = getattr(self, field)
      ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and (value > low if low_open else value >= low)
            and (high is None or value <= high))
      if not ok:
        bound = f"{'>' if low_open else '>='} {low:g}" + (f" and <= {high:g}" if high else "")
        raise errors.ConfigError(f"relief {field} = {value!r}: need a finite number {bound}")

  def to_dict(self) -> dict[str, Any]:
    """The parameters as a plain dict (JSON-ready: the records' 'compressor' entry)."""
    return dataclasses.asdict(self)


def normals_to_gradients(normals: np.ndarray, min_nz: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
  """(p, q) = (−n_x/n_z, −n_y/n_z) per pixel, [H, W] each, n_z clamped to ≥ min_nz."""
  normals = np.asarray(normals, np.float64)
  nz = np.maximum(normals[..., 2], min_nz)
  return -normals[..., 0] / nz, -normals[..., 1] / nz


def compress_magnitude(magnitude: np.ndarray, alpha: float) -> np.ndarray:
  """C(x) = ln(1 + αx)/α (x for α = 0); increasing in x, decreasing in α."""
  magnitude = np.asarray(magnitude, np.float64)
  if alpha < 1e-12:  # ln(1 + αx)/α → x; tiny (subnormal) α would lose all precision.
    return magnitude
  return np.log1p(alpha * magnitude) / alpha


def compress_gradients(gx: np.ndarray, gy: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
  """g · C(|g|)/|g| (the factor → 1 as |g| → 0), same shapes as the inputs."""
  magnitude = np.hypot(gx, gy)
  factor = np.where(magnitude > 1e-12,
                    compress_magnitude(magnitude, alpha) / np.maximum(magnitude, 1e-12), 1.0)
  return gx * factor, gy * factor


def edge_average(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Per-pixel gradients moved to the staggered edges by averaging the two ends.

  Returns gx [H, W − 1] (edge (i, j)–(i, j+1)) and gy [H − 1, W] (edge (i, j)–(i+1, j)).
  """
  return 0.5 * (p[:, 1:] + p[:, :-1]), 0.5 * (q[1:, :] + q[:-1, :])


def kept_edges(p: np.ndarray, q: np.ndarray, mask: np.ndarray, depth_height_px: np.ndarray | None,
               params: ReliefParams) -> tuple[np.ndarray, np.ndarray]:
  """Which edges keep their gradient: both ends relief, no depth discontinuity.

  Args:
    p, q: [H, W] raw per-pixel gradients (before compression).
    mask: [H, W] bool relief pixels.
    depth_height_px: [H, W] height from depth (−depth/pixel_size) or None.
    params: thresholds τ_abs = depth_jump_px, τ_rel = depth_jump_rel.

  Returns:
    bool keep_x [H, W − 1], keep_y [H − 1, W] on the edges of :func:`edge_average`.
  """
  keep_x = mask[:, 1:] & mask[:, :-1]
  keep_y = mask[1:, :] & mask[:-1, :]
  if depth_height_px is not None:
    tau, rel = params.depth_jump_px, params.depth_jump_rel
    consistent = lambda step, g: np.abs(step - g) <= tau + rel * np.abs(g)  # pylint: disable=unnecessary-lambda-assignment
    dx = depth_height_px[:, 1:] - depth_height_px[:, :-1]
    dy = depth_height_px[1:, :] - depth_height_px[:-1, :]
    keep_x &= consistent(dx, p[:, 1:]) & consistent(dx, p[:, :-1])
    keep_y &= consistent(dy, q[1:, :]) & consistent(dy, q[:-1, :])
  return keep_x, keep_y


def divergence(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
  """Staggered divergence [H, W]: gx[i, j] − gx[i, j−1] + gy[i, j] − gy[i−1, j] (0 outside)."""
  rows, cols = gy.shape[0] + 1, gx.shape[1] + 1
  div = np.zeros((rows, cols), np.float64)
  div[:, :-1] += gx
  div[:, 1:] -= gx
  div[:-1, :] += gy
  div[1:, :] -= gy
  return div


def solve_poisson(gx: np.ndarray, gy: np.ndarray, screen_weight: float = 0.0) -> np.ndarray:
  """Least-squares height from edge gradients by DCT (Neumann boundary), [H, W].

  Solves (L − μ) h = div g, L the reflected-border 5-point Laplacian:
  ĥ = DCT(div)/(λ_k + λ_l − μ), λ_k = 2 cos(πk/N) − 2. With μ = 0 the
  result has zero mean; it reproduces h exactly (to float64 round-off) when
  gx, gy are the forward differences of h.
  """
  div = divergence(gx, gy)
  rows, cols = div.shape
  lam_y = 2.0 * np.cos(np.pi * np.arange(rows) / rows) - 2.0
  lam_x = 2.0 * np.cos(np.pi * np.arange(cols) / cols) - 2.0
  denom = lam_y[:, None] + lam_x[None, :] - float(screen_weight)
  coeffs = scipy.fft.dctn(div, type=2, norm="ortho", workers=-1)
  if screen_weight <= 0:
    denom[0, 0] = 1.0
    coeffs[0, 0] = 0.0
  return scipy.fft.idctn(coeffs / denom, type=2, norm="ortho", workers=-1)


def _masked_gaussian(values: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
  weight = scipy.ndimage.gaussian_filter(mask.astype(np.float64), sigma, mode="nearest")
  blurred = scipy.ndimage.gaussian_filter(np.where(mask, values, 0.0), sigma, mode="nearest")
  return np.where(mask, blurred / np.maximum(weight, 1e-12), 0.0)


def relief_from_normals(normals: np.ndarray, coverage: np.ndarray, depth: np.ndarray | None = None,
                        pixel_size: float = 1.0, params: ReliefParams = ReliefParams()) -> dict[str, Any]:
  """Bas-relief height map in gray levels from a camera-space normal image.

  Args:
    normals: [H, W, 3] unit normals (x right, y down, z to the viewer).
    coverage: [H, W] fraction covered (or a bool mask).
    depth: optional [H, W] distance from the image plane, world units; enables
      the depth-discontinuity test.
    pixel_size: world units per pixel (converts depth to pixel units).
    params: ReliefParams.

  Returns:
    {"height": [H, W] float32 in [0, top_level], background exactly 0,
     "mask": [H, W] bool, "raw_range_px": height range before the final
     scaling (pixel units), "suppressed_edges": count of zeroed edges inside
     the mask}.
  """
  coverage = np.asarray(coverage, np.float64)
  mask = coverage >= params.mask_threshold
  p, q = normals_to_gradients(normals, params.min_nz)
  depth_height = None if depth is None else -np.asarray(depth, np.float64) / float(pixel_size)
  keep_x, keep_y = kept_edges(p, q, mask, depth_height, params)
  suppressed = int(np.sum(mask[:, 1:] & mask[:, :-1] & ~keep_x)
                   + np.sum(mask[1:, :] & mask[:-1, :] & ~keep_y))
  # Compress per pixel: the magnitude needs both components.
  pc, qc = compress_gradients(p, q, params.alpha)
  if params.detail_boost > 0:
    pc, qc = boost_detail(pc, mask, params), boost_detail(qc, mask, params)
  gx, gy = edge_average(pc, qc)
  height = solve_poisson(np.where(keep_x, gx, 0.0), np.where(keep_y, gy, 0.0), params.screen_weight)
  fitted = fit_range(height, mask, params.top_level)
  return {"height": fitted["height"], "mask": mask, "raw_range_px": fitted["raw_range_px"],
          "suppressed_edges": suppressed}


def boost_detail(g: np.ndarray, mask: np.ndarray, params: ReliefParams) -> np.ndarray:
  """G_σ g + (1 + β)(g − G_σ g) inside the mask (σ = detail_sigma_px, β = detail_boost)."""
  base = _masked_gaussian(g, mask, params.detail_sigma_px)
  return np.where(mask, base + (1.0 + params.detail_boost) * (g - base), g)


def fit_range(height: np.ndarray, mask: np.ndarray,
              top_level: float = quantize.MAX_LEVEL_8BIT) -> dict[str, Any]:
  """Background to 0, below-background clipped, max scaled to `top_level` (gray levels)."""
  if not np.any(mask):
    return {"height": np.zeros(height.shape, np.float32), "raw_range_px": 0.0}
  background = height[~mask]
  level = float(np.median(background)) if background.size else float(height.min())
  relief = np.where(mask, np.maximum(height - level, 0.0), 0.0)
  top = float(relief.max())
  scale = top_level / top if top > 0 else 0.0
  return {"height": np.clip(relief * scale, 0.0, top_level).astype(np.float32), "raw_range_px": top}
