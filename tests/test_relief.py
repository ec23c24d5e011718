"""Relief solids and displacement mapping."""

import numpy as np
import pytest
import trimesh

from gdc_jax import relief


@pytest.mark.parametrize("shape", [(2, 2), (5, 7), (13, 4)])
def test_solid_is_watertight_outward_and_counted(shape):
  h = np.random.default_rng(0).uniform(0, 20, shape)
  vertices, faces = relief.relief_solid(h, z_scale=0.5, base=3.0, pixel_size=2.0)
  mesh = trimesh.Trimesh(vertices, faces, process=False)
  assert len(vertices) == relief.relief_vertex_count(*shape) == shape[0] * shape[1] + 2 * sum(shape) - 3
  assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume
  assert mesh.volume > 0


def test_solid_volume_of_a_constant_map_is_exact():
  vertices, faces = relief.relief_solid(np.full((6, 9), 10.0), z_scale=0.5, base=2.0, pixel_size=3.0)
  mesh = trimesh.Trimesh(vertices, faces, process=False)
  np.testing.assert_allclose(mesh.volume, (10 * 0.5 + 2.0) * (5 * 3.0) * (8 * 3.0), rtol=1e-9)


def test_image_reads_the_right_way_up_and_surface_only():
  h = np.zeros((4, 5))
  h[0, 0] = 10.0  # top-left pixel of the image
  vertices, faces = relief.relief_solid(h, surface_only=True)
  assert len(vertices) == 20 and len(faces) == 2 * 3 * 4
  top = vertices[np.argmax(vertices[:, 2])]
  np.testing.assert_array_equal(top, [0.0, 3.0, 10.0])  # x left, y at the top (max)
  mesh = trimesh.Trimesh(vertices, faces, process=False)
  assert np.all(mesh.face_normals[:, 2] > 0)


def test_solid_refuses_nan_and_no_base():
  with pytest.raises(ValueError, match="NaN"):
    relief.relief_solid(np.array([[0.0, np.nan], [1.0, 2.0]]))
  with pytest.raises(ValueError, match="base"):
    relief.relief_solid(np.zeros((3, 3)), base=0.0)


def test_bilinear_sample_is_exact_for_linear_maps():
  rows, cols = 9, 13
  i, j = np.mgrid[:rows, :cols]
  image = 3.0 * j - 2.0 * i + 5.0
  uv = np.random.default_rng(1).uniform(0, 1, (50, 2))
  x, y = uv[:, 0] * (cols - 1), (1 - uv[:, 1]) * (rows - 1)
  np.testing.assert_allclose(relief.bilinear_sample(image, uv), 3.0 * x - 2.0 * y + 5.0, rtol=1e-12)
  corners = relief.bilinear_sample(image, np.array([[0, 1], [1, 1], [0, 0], [1, 0], [2, -1]]))
  np.testing.assert_allclose(corners, [image[0, 0], image[0, -1], image[-1, 0], image[-1, -1],
                                       image[-1, -1]])


def _plane_with_uv(n=4):
  v, u = np.mgrid[:n, :n] / (n - 1)
  vertices = np.stack([u, v, np.zeros_like(u)], -1).reshape(-1, 3)
  uv = np.stack([u, v], -1).reshape(-1, 2)
  idx = np.arange(n * n).reshape(n, n)
  faces = np.concatenate([np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1]], -1).reshape(-1, 3),
                          np.stack([idx[1:, 1:], idx[1:, :-1], idx[:-1, 1:]], -1).reshape(-1, 3)])
  return vertices, faces, uv


def test_displacement_of_a_plane_follows_the_height():
  vertices, faces, uv = _plane_with_uv()
  i, j = np.mgrid[:16, :16]
  height = 10.0 * j  # rises with u
  out_v, out_f, out_uv = relief.displace(vertices, faces, uv, height, amount=2.0, subdivisions=2)
  assert len(out_f) == 16 * len(faces) and out_uv.shape == (len(out_v), 2)
  want_z = 2.0 * (10.0 * out_uv[:, 0] * 15) / 255.0
  np.testing.assert_allclose(out_v[:, 2], want_z, atol=1e-12)
  np.testing.assert_allclose(out_v[:, :2], out_uv, atol=1e-12)  # moved along +z only


def test_vertices_split_at_a_seam_move_together():
  vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
  faces = np.array([[0, 1, 2], [3, 4, 5]])
  normals = relief.shared_vertex_normals(vertices, faces)
  np.testing.assert_allclose(normals, np.tile([0, 0, 1.0], (6, 1)))
  tilted = vertices.copy()
  tilted[4, 2] = 1.0
  normals = relief.shared_vertex_normals(tilted, faces)
  np.testing.assert_allclose(normals[1], normals[3])
  np.testing.assert_allclose(normals[2], normals[5])
