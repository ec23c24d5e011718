"""Relief solids and displacement mapping."""

import numpy as np
import pytest
import trimesh

from gdc_jax.surfaces import relief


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


# ----------------------------------------------------------------------------
# Error-bounded simplification (pydelatin)


def _smooth_relief(shape=(48, 64), seed=0):
  """A smooth relief in gray levels with sub-level detail (a restored map's kind)."""
  rng = np.random.default_rng(seed)
  i, j = np.mgrid[:shape[0], :shape[1]]
  h = 120 + 30 * np.sin(j / 15.0 + rng.uniform(0, 3)) * np.cos(i / 19.0) + 0.4 * j
  h[10:20, 30:40] = 200.0  # a plateau with steep sides
  return h.astype(np.float32)


def max_vertical_deviation(vertices, faces, height, *, z_scale=1.0, base=0.0, pixel_size=1.0):
  """max over pixels |surface(x, y) − (base + z_scale·h)|: the top faces linearly interpolated."""
  import matplotlib.tri as mtri  # pylint: disable=g-import-not-at-top

  rows, cols = height.shape
  top = faces[np.all(vertices[faces][..., 2] > 0, axis=1)] if base > 0 else faces
  used = np.unique(top)
  remap = np.full(len(vertices), -1)
  remap[used] = np.arange(len(used))
  v = vertices[used]
  tri = mtri.Triangulation(v[:, 0], v[:, 1], remap[top])
  i, j = np.mgrid[:rows, :cols]
  surface = mtri.LinearTriInterpolator(tri, v[:, 2])(pixel_size * j, pixel_size * (rows - 1 - i))
  assert not np.ma.is_masked(surface) or not surface.mask.any(), "a pixel outside the surface"
  return float(np.max(np.abs(np.asarray(surface) - (base + z_scale * height.astype(np.float64)))))


@pytest.mark.parametrize("max_error,z_scale", [(0.1, 1.0), (0.5, 0.25), (2.0, 2.0)])
def test_simplified_solid_is_watertight_and_within_the_error(max_error, z_scale):
  h = _smooth_relief()
  full_v, full_f = relief.relief_solid(h, z_scale=z_scale, base=3.0, pixel_size=0.5)
  vertices, faces = relief.relief_solid(h, z_scale=z_scale, base=3.0, pixel_size=0.5,
                                        max_error=max_error)
  mesh = trimesh.Trimesh(vertices, faces, process=False)
  assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume
  assert len(faces) < len(full_f) / 2
  full_volume = trimesh.Trimesh(full_v, full_f, process=False).volume
  # The volumes differ by at most max_error over the area, and the mesh lies within the bound.
  assert abs(mesh.volume - full_volume) <= max_error * (47 * 0.5) * (63 * 0.5)
  deviation = max_vertical_deviation(vertices, faces, h, z_scale=z_scale, base=3.0, pixel_size=0.5)
  assert 0 < deviation <= max_error


def test_simplified_surface_of_a_plane_is_two_triangles_and_full_grid_at_zero():
  i, j = np.mgrid[:9, :13]
  vertices, faces = relief.relief_solid(2.0 * j - 1.0 * i + 50.0, surface_only=True, max_error=0.01)
  assert len(faces) == 2 and len(vertices) == 4
  assert np.all(trimesh.Trimesh(vertices, faces, process=False).face_normals[:, 2] > 0)
  h = _smooth_relief((20, 30))
  exact_v, exact_f = relief.relief_solid(h, base=2.0, max_error=0.0)
  assert len(exact_v) == relief.relief_vertex_count(20, 30)
  assert max_vertical_deviation(exact_v, exact_f, h, base=2.0) < 1e-9


def test_boundary_ring_of_the_full_grid_runs_once_around():
  rows, cols = 4, 5
  points = np.stack(np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij"), -1).reshape(-1, 2)
  ring = relief.boundary_ring(points, rows, cols)
  np.testing.assert_array_equal(ring, [0, 1, 2, 3, 4, 9, 14, 19, 18, 17, 16, 15, 10, 5])
