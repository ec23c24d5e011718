"""Geometry against closed forms: planes, paraboloids, quadratics, meshes."""

import numpy as np
import pytest

from gdc_jax.core import geometry


def _grid(rows, cols):
  jj, ii = np.meshgrid(np.arange(cols, dtype=np.float64), np.arange(rows, dtype=np.float64))
  return jj, ii  # x = column, y = row


@pytest.mark.parametrize("a,b,c", [(0.0, 0.0, 3.0), (0.5, -1.25, 10.0), (3.0, 2.0, -4.0)])
def test_plane_normals_are_constant_closed_form(a, b, c):
  x, y = _grid(7, 9)
  height = a * x + b * y + c
  n = np.asarray(geometry.normals(height))
  expected = np.array([-a, -b, 1.0]) / np.sqrt(1 + a * a + b * b)
  assert n.shape == (6, 8, 3)
  np.testing.assert_allclose(n, np.broadcast_to(expected, n.shape), atol=1e-6)


def test_paraboloid_normals_match_closed_form_at_half_pixel():
  # h = k (x² + y²): forward differences are exact derivatives at the half pixel:
  # f_x[i, j] = k (2 j + 1), f_y[i, j] = k (2 i + 1).
  k = 0.05
  x, y = _grid(16, 20)
  height = k * (x * x + y * y)
  n = np.asarray(geometry.normals(height), np.float64)
  fx = k * (2 * x[:-1, :-1] + 1)
  fy = k * (2 * y[:-1, :-1] + 1)
  expected = np.stack([-fx, -fy, np.ones_like(fx)], -1) / np.sqrt(1 + fx**2 + fy**2)[..., None]
  np.testing.assert_allclose(n, expected, atol=1e-6)
  np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-6)


def test_z_scale_scales_slopes():
  x, _ = _grid(4, 5)
  n = np.asarray(geometry.normals(x, z_scale=2.0))
  np.testing.assert_allclose(n[..., 0], -2 / np.sqrt(5), atol=1e-6)


def test_central_gradient_and_laplacian_exact_on_quadratics():
  x, y = _grid(12, 13)
  a, b, c, d, e = 0.3, -0.7, 0.2, 1.5, -2.0
  height = a * x**2 + b * y**2 + c * x * y + d * x + e * y + 4.0
  g = np.asarray(geometry.gradient(height, scheme="central"), np.float64)
  xi, yi = x[1:-1, 1:-1], y[1:-1, 1:-1]
  np.testing.assert_allclose(g[..., 0], 2 * a * xi + c * yi + d, atol=1e-4)
  np.testing.assert_allclose(g[..., 1], 2 * b * yi + c * xi + e, atol=1e-4)
  lap = np.asarray(geometry.laplacian(height), np.float64)
  assert lap.shape == (10, 11)
  np.testing.assert_allclose(lap, 2 * a + 2 * b, atol=1e-4)


def test_forward_gradient_exact_at_half_pixel_on_quadratics():
  x, y = _grid(6, 7)
  height = 0.5 * x**2 - 0.25 * y**2
  g = np.asarray(geometry.gradient(height))
  assert g.shape == (5, 6, 2)
  np.testing.assert_allclose(g[..., 0], x[:-1, :-1] + 0.5, atol=1e-5)
  np.testing.assert_allclose(g[..., 1], -0.5 * y[:-1, :-1] - 0.25, atol=1e-5)


def test_unknown_scheme_raises():
  with pytest.raises(ValueError, match="scheme"):
    geometry.gradient(np.zeros((3, 3)), scheme="backward")


def test_boundary_masks_drop_values_touching_invalid_pixels():
  mask = np.ones((5, 5), bool)
  mask[2, 2] = False
  fwd = np.asarray(geometry.forward_mask(mask))
  # Values reading (2, 2): (2, 2) itself, its left (2, 1) and upper (1, 2) neighbours.
  assert not fwd[2, 2] and not fwd[2, 1] and not fwd[1, 2]
  assert fwd.sum() == 16 - 3
  inner = np.asarray(geometry.interior_mask(mask))
  assert inner.shape == (3, 3)
  assert inner.sum() == 9 - 5  # the center and its four neighbours


def test_heightfield_mesh_counts_orientation_and_face_normals():
  rng = np.random.default_rng(0)
  height = rng.uniform(0, 5, size=(6, 8))
  vertices, faces = geometry.heightfield_mesh(height, z_scale=2.0)
  assert vertices.shape == (48, 3) and faces.shape == (2 * 5 * 7, 3)
  np.testing.assert_allclose(vertices[8 * 2 + 3], [3, 2, 2.0 * height[2, 3]])
  fn = np.asarray(geometry.face_normals(vertices, faces))
  assert np.all(fn[:, 2] > 0), "faces must point to +z"
  grid = np.asarray(geometry.face_grid_normals(height, z_scale=2.0)).reshape(-1, 3)
  np.testing.assert_allclose(fn, grid, atol=1e-5)
  # Triangle 0 of each quad is the forward-difference normal of Eq. 3.
  eq3 = np.asarray(geometry.normals(height, z_scale=2.0))
  np.testing.assert_allclose(np.asarray(geometry.face_grid_normals(height, 2.0))[..., 0, :], eq3,
                             atol=1e-6)


def test_heightfield_mesh_mask_drops_faces():
  mask = np.ones((4, 4), bool)
  mask[0, 0] = False
  _, faces = geometry.heightfield_mesh(np.zeros((4, 4)), mask=mask)
  assert len(faces) == 2 * 9 - 1
  assert not np.any(faces == 0)


def test_heightfield_mesh_rejects_degenerate_maps():
  with pytest.raises(ValueError, match="H, W >= 2"):
    geometry.heightfield_mesh(np.zeros((1, 5)))
