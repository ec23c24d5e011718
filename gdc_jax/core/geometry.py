"""Geometry of height fields: differences, normals, Laplacian, triangle meshes.

Conventions (used by losses, metrics, baselines and export alike):
  * A height map is an array [..., H, W] in gray levels; pixel spacing is 1,
    so slopes are gray levels per pixel. ``z_scale`` multiplies heights
    (default 1: one gray level per pixel spacing).
  * x runs along columns (axis −1), y along rows (axis −2). The vertex of
    pixel (row i, column j) is (x, y, z) = (j, i, z_scale · h[i, j]).
  * Boundary handling is "valid": nothing is padded. Forward differences,
    normals and faces live on the (H − 1) × (W − 1) grid of pixels that have
    a right and a lower neighbour; central differences and the 5-point
    Laplacian live on the (H − 2) × (W − 2) interior. The matching masks
    (:func:`forward_mask`, :func:`interior_mask`) keep a value only where
    every pixel it reads is valid.

All functions are pure jax.numpy and accept numpy arrays, except the mesh
functions (heightfield_mesh, face normals), which are numpy float64 like
the mesh coordinates they serve.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def forward_differences(height, z_scale: float = 1.0):
  """(f_x, f_y) by forward differences, each [..., H − 1, W − 1].

  f_x[i, j] = z·(h[i, j+1] − h[i, j]),  f_y[i, j] = z·(h[i+1, j] − h[i, j]).
  Exact for linear functions; for quadratics it is the derivative at the
  half-pixel (j + ½ resp. i + ½).
  """
  height = jnp.asarray(height)
  base = height[..., :-1, :-1]
  fx = (height[..., :-1, 1:] - base) * z_scale
  fy = (height[..., 1:, :-1] - base) * z_scale
  return fx, fy


def central_differences(height, z_scale: float = 1.0):
  """(f_x, f_y) by central differences on the interior, each [..., H − 2, W − 2].

  f_x[i, j] = z·(h[i, j+1] − h[i, j−1]) / 2 (indices of the full map); exact
  at the pixel for quadratics.
  """
  height = jnp.asarray(height)
  fx = (height[..., 1:-1, 2:] - height[..., 1:-1, :-2]) * (0.5 * z_scale)
  fy = (height[..., 2:, 1:-1] - height[..., :-2, 1:-1]) * (0.5 * z_scale)
  return fx, fy


def gradient(height, z_scale: float = 1.0, scheme: str = "forward"):
  """∇h as a [..., h', w', 2] array (f_x, f_y); scheme 'forward' or 'central'.

  'forward' (the default, used by the gradient loss, Eq. 7, and by the
  normals, Eq. 3) lives on [H − 1, W − 1]; 'central' on [H − 2, W − 2].
  """
  if scheme == "forward":
    fx, fy = forward_differences(height, z_scale)
  elif scheme == "central":
    fx, fy = central_differences(height, z_scale)
  else:
    raise ValueError(f"unknown difference scheme {scheme!r}; use 'forward' or 'central'")
  return jnp.stack([fx, fy], axis=-1)


def laplacian(height, z_scale: float = 1.0):
  """5-point Laplacian on the interior, [..., H − 2, W − 2].

  Δh[i, j] = z·(h[i, j−1] + h[i, j+1] + h[i−1, j] + h[i+1, j] − 4 h[i, j]);
  exact for quadratics (Δ(a x² + b y² + c xy + …) = 2a + 2b).
  """
  height = jnp.asarray(height)
  center = height[..., 1:-1, 1:-1]
  lap = (height[..., 1:-1, :-2] + height[..., 1:-1, 2:] + height[..., :-2, 1:-1]
         + height[..., 2:, 1:-1] - 4.0 * center)
  return lap * z_scale


def normals(height, z_scale: float = 1.0):
  """Unit normals n = (−f_x, −f_y, 1) / sqrt(1 + f_x² + f_y²) (Eq. 3), [..., H − 1, W − 1, 3].

  Forward differences; n[i, j] is also the normal of the mesh face
  (v[i, j], v[i, j+1], v[i+1, j]) of :func:`heightfield_mesh`.
  """
  fx, fy = forward_differences(height, z_scale)
  n = jnp.stack([-fx, -fy, jnp.ones_like(fx)], axis=-1)
  return n / jnp.sqrt(1.0 + fx * fx + fy * fy)[..., None]


def forward_mask(mask):
  """Validity of forward-difference values: pixel, right and lower neighbour all valid."""
  mask = jnp.asarray(mask, bool)
  return mask[..., :-1, :-1] & mask[..., :-1, 1:] & mask[..., 1:, :-1]


def interior_mask(mask):
  """Validity of 5-point stencil values: the pixel and its four neighbours all valid."""
  mask = jnp.asarray(mask, bool)
  return (mask[..., 1:-1, 1:-1] & mask[..., 1:-1, :-2] & mask[..., 1:-1, 2:]
          & mask[..., :-2, 1:-1] & mask[..., 2:, 1:-1])


def face_grid_normals(height, z_scale: float = 1.0):
  """Unit normals of both triangles of every pixel quad, [..., H − 1, W − 1, 2, 3].

  Triangle 0 is (v[i, j], v[i, j+1], v[i+1, j]) with normal
  (−(h01 − h00), −(h10 − h00), 1)/‖·‖; triangle 1 is
  (v[i+1, j+1], v[i+1, j], v[i, j+1]) with normal
  (−(h11 − h10), −(h11 − h01), 1)/‖·‖. Both point towards +z. The order
  matches the faces of :func:`heightfield_mesh` (quads row-major, then the
  two triangles).
  """
  height = jnp.asarray(height) * z_scale
  h00 = height[..., :-1, :-1]
  h01 = height[..., :-1, 1:]
  h10 = height[..., 1:, :-1]
  h11 = height[..., 1:, 1:]
  ones = jnp.ones_like(h00)
  n0 = jnp.stack([-(h01 - h00), -(h10 - h00), ones], axis=-1)
  n1 = jnp.stack([-(h11 - h10), -(h11 - h01), ones], axis=-1)
  n = jnp.stack([n0, n1], axis=-2)
  return n / jnp.linalg.norm(n, axis=-1, keepdims=True)


def face_grid_mask(mask):
  """Validity of the faces of :func:`face_grid_normals`: all three vertices valid, [..., H−1, W−1, 2]."""
  mask = jnp.asarray(mask, bool)
  m00, m01 = mask[..., :-1, :-1], mask[..., :-1, 1:]
  m10, m11 = mask[..., 1:, :-1], mask[..., 1:, 1:]
  return jnp.stack([m00 & m01 & m10, m11 & m10 & m01], axis=-1)


def heightfield_mesh(height, z_scale: float = 1.0, mask=None):
  """Triangle mesh of a height field: two triangles per pixel quad (numpy).

  Args:
    height: [H, W] heights in gray levels.
    z_scale: z = height · z_scale; x, y are pixel indices (spacing 1).
    mask: optional [H, W] validity; faces touching an invalid pixel are dropped
      (vertices are kept so indices stay i·W + j).

  Returns:
    vertices [H·W, 3] float64 (x = column, y = row, z) and faces
    [2·(H−1)·(W−1), 3] int64 (fewer with a mask), oriented so that the
    normals point to +z, in the order of :func:`face_grid_normals`.
  """
  height = np.asarray(height, np.float64)
  if height.ndim != 2 or min(height.shape) < 2:
    raise ValueError(f"heightfield_mesh needs a [H, W] map with H, W >= 2, got {height.shape}")
  rows, cols = height.shape
  jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
  vertices = np.stack([jj, ii, height * z_scale], axis=-1).reshape(-1, 3).astype(np.float64)
  idx = np.arange(rows * cols).reshape(rows, cols)
  v00, v01 = idx[:-1, :-1], idx[:-1, 1:]
  v10, v11 = idx[1:, :-1], idx[1:, 1:]
  t0 = np.stack([v00, v01, v10], axis=-1)
  t1 = np.stack([v11, v10, v01], axis=-1)
  faces = np.stack([t0, t1], axis=-2).reshape(-1, 3).astype(np.int64)
  if mask is not None:
    keep = np.asarray(face_grid_mask(np.asarray(mask, bool))).reshape(-1)
    faces = faces[keep]
  return vertices, faces


def face_area_normals(vertices, faces) -> np.ndarray:
  """Area-weighted triangle normals, (v1 − v0) × (v2 − v0), [F, 3] float64 (numpy).

  ‖n‖ = 2·area of the triangle; the direction follows the winding (counter-
  clockwise seen from the tip of n). Vertex normals average these, so large
  faces weigh more (gdc_jax.surfaces.relief).
  """
  vertices = np.asarray(vertices, np.float64)
  tri = vertices[np.asarray(faces)]
  return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def face_normals(vertices, faces) -> np.ndarray:
  """Unit normals of triangles, n = (v1 − v0) × (v2 − v0) / ‖·‖, [F, 3] float64 (numpy)."""
  n = face_area_normals(vertices, faces)
  return n / np.linalg.norm(n, axis=-1, keepdims=True)
