"""From height maps to objects: printable relief solids and displaced meshes.

Relief solid (for slicers and CNC software). The top surface triangulates
grid points (i, j) of the height map, lifted by the base thickness; the
solid is closed by four walls down to z = 0 and a flat bottom fanned from
one centre vertex:

    top:    V points        (x, y, z) = (s·j, s·(H − 1 − i), base + z_scale·h[i, j])
    bottom: the B points of the top on the image border, at z = 0, plus 1 centre vertex
    faces:  F top + 2·B wall + B bottom

with s the pixel size. Rows are flipped (y = H − 1 − i) so that the solid
seen from +z reads like the image (image rows run downwards, y runs up);
every normal points outwards. The surface alone (``surface_only``) is the
top without the base offset.

The top surface is either
  * the full grid (``max_error = 0``): V = H·W, F = 2·(H − 1)·(W − 1), the
    mesh of :func:`gdc_jax.core.geometry.heightfield_mesh`, B = 2·(H + W) − 4; or
  * error-bounded (``max_error > 0``): pydelatin's greedy Delaunay
    triangulation of the height map (Garland and Heckbert 1995, the "hmm"
    tool), which inserts grid points until the surface, linearly
    interpolated over each triangle, is within max_error of z_scale·h at
    *every* pixel. Its corners are grid corners and its border vertices lie
    on the image edges; the walls are built from exactly those border
    vertices in order around the image, so the solid stays closed.

Displacement (the paper's bottle, Fig. 13): every vertex of a base mesh
moves along its unit vertex normal by amount · h(u, v) / 255, with h
sampled bilinearly at the vertex's texture coordinates (u right, v up, as in
OBJ: pixel (row, col) = ((1 − v)·(H − 1), u·(W − 1)), clamped to the
image). Midpoint subdivision first (each step ×4 faces, UVs interpolated)
gives the detail vertices to live on. Normals are area-weighted averages of
face normals over vertices that share a position, so vertices split at a UV
seam move together.

Float32. STL stores vertices in float32, and so do the tools that read PLY
and OBJ. Both functions refuse, as a ReliefError naming the parameter and
its value, what float32 cannot hold: a coordinate beyond FLOAT32_MAX
(checked from the extents before any array is made, so numpy warns of no
overflow) and, for the relief, a face whose area is zero in float32 (a pixel
size too small, a base too thin); displacement also refuses NaN or Inf UVs.
"""

from __future__ import annotations

import math

import numpy as np

from gdc_jax import errors
from gdc_jax.core import geometry
from gdc_jax.core import quantize

# pydelatin works in float32: its bound is tightened by this fraction of the
# largest |height| (about 8 float32 ulps) so the float64 surface honours it.
FLOAT32_MARGIN = 1e-6
# Mesh defaults of `gdc restore --mesh`, `gdc mesh` and the page (mesh units; heights in gray levels).
DEFAULT_Z_SCALE = 1.0  # mesh units per gray level
DEFAULT_BASE = 10.0  # thickness under level 0
DEFAULT_PIXEL_SIZE = 1.0  # mesh units between pixels
DEFAULT_MAX_ERROR_LEVELS = 0.1  # simplification bound, gray levels (× z-scale in mesh units)
FLOAT32_MAX = float(np.finfo(np.float32).max)  # the largest coordinate a written mesh holds
_AREA_CHUNK = 1 << 20  # faces per step of the float32 area check (bounded memory)


class ReliefError(errors.UserError, ValueError):
  """A parameter (base, pixel_size, z_scale, amount, uv, vertices) whose mesh cannot be made
  (shading.ShadeError: one that cannot be shaded).

  str() is '<parameter> <value> <reason>'; a front end names the parameter its
  own way (a flag: ``error.named("--base")``).
  """

  def __init__(self, parameter: str, value: float | None, reason: str):
    self.parameter, self.value, self.reason = parameter, value, reason
    super().__init__(self.named(parameter))

  def named(self, name: str) -> str:
    """The message with `name` for the parameter."""
    return f"{name}: {self.reason}" if self.value is None else f"{name} {self.value:g} {self.reason}"


def _beyond_float32(reach: float) -> str:
  return (f"{reach:g}, beyond float32's largest {FLOAT32_MAX:.4g} (meshes are written in "
          "float32)")


def zero_area_faces(vertices, faces) -> np.ndarray:
  """Whether each face [F] has zero area with its corners in float32 (as a mesh file has them).

  The cross product (v1 − v0) × (v2 − v0) is formed in float32; an overflow
  to inf counts as an area (the coordinates themselves are checked apart).
  """
  corners = np.asarray(vertices, np.float32)
  faces = np.asarray(faces)
  zero = np.zeros(len(faces), bool)
  with np.errstate(over="ignore", under="ignore", invalid="ignore"):
    for start in range(0, len(faces), _AREA_CHUNK):
      tri = corners[faces[start:start + _AREA_CHUNK]]
      cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
      zero[start:start + len(tri)] = ~np.any(cross != 0, axis=-1)
  return zero


def max_error(max_error_mesh: float | None, z_scale: float) -> float:
  """A simplification bound in mesh z units: the given one, or DEFAULT_MAX_ERROR_LEVELS × z_scale."""
  return DEFAULT_MAX_ERROR_LEVELS * z_scale if max_error_mesh is None else max_error_mesh


def boundary_ring(points, rows: int, cols: int) -> np.ndarray:
  """Indices of the points on the image border, once around.

  points: [V, 2] grid positions (row i, column j). The order is the top row
  (i = 0, j rising), the right column (j = W − 1, i rising), the bottom row
  (j falling) and the left column (i falling), i.e. by the distance along
  the border from (0, 0); each corner comes once. For the full grid (points
  row-major) this is the top row, right column, bottom, left.
  """
  i, j = np.asarray(points).T
  along = np.select(
      [i == 0, j == cols - 1, i == rows - 1, j == 0],
      [j, (cols - 1) + i, (cols - 1) + (rows - 1) + (cols - 1 - j),
       2 * (cols - 1) + (rows - 1) + (rows - 1 - i)], default=-1)
  on_border = np.flatnonzero(along >= 0)
  return on_border[np.argsort(along[on_border], kind="stable")]


def relief_vertex_count(rows: int, cols: int, surface_only: bool = False) -> int:
  """Vertices of :func:`relief_solid` on the full grid: H·W (+ 2·(H + W) − 4 + 1 for the solid)."""
  return rows * cols + (0 if surface_only else 2 * (rows + cols) - 4 + 1)


def surface_triangulation(height_gray, max_error_gray: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
  """Grid points and triangles of the top surface (see module docstring).

  Args:
    height_gray: [H, W] finite heights, H, W ≥ 2.
    max_error_gray: largest vertical distance, in the units of height_gray,
      between the triangulated surface and the height at any pixel; 0 keeps
      every grid point (the exact mesh).

  Returns:
    points [V, 2] int64 (row i, column j) and faces [F, 3] int64, wound
    counter-clockwise seen from +z in the solid's frame (x = j, y = H − 1 − i).
  """
  height = np.asarray(height_gray)
  rows, cols = height.shape
  tightened = max_error_gray - FLOAT32_MARGIN * float(np.max(np.abs(height), initial=0.0))
  if max_error_gray <= 0 or tightened <= 0:
    ii, jj = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    _, faces = geometry.heightfield_mesh(height)
    # heightfield_mesh faces point up with y = i; the row flip mirrors them.
    return np.stack([ii.ravel(), jj.ravel()], -1), np.ascontiguousarray(faces[:, ::-1])
  from pydelatin import Delatin  # pylint: disable=g-import-not-at-top

  tin = Delatin(np.ascontiguousarray(height, np.float32), max_error=tightened)
  xyz = tin.vertices  # (x = j, y = H − 1 − i, z = h), counter-clockwise triangles
  points = np.stack([rows - 1 - np.round(xyz[:, 1]), np.round(xyz[:, 0])], -1).astype(np.int64)
  if not np.allclose(xyz[:, 2], height[points[:, 0], points[:, 1]], rtol=1e-6, atol=1e-4):
    raise RuntimeError("pydelatin returned vertices in an unexpected frame (rows not flipped?)")
  return points, tin.triangles.astype(np.int64)


def relief_solid(height_gray, *, z_scale: float = DEFAULT_Z_SCALE, base: float = DEFAULT_BASE,
                 pixel_size: float = DEFAULT_PIXEL_SIZE,
                 surface_only: bool = False, max_error: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
  """Closed relief solid (or its top surface) of a height map, see module docstring.

  Args:
    height_gray: [H, W] finite heights in gray levels, H, W ≥ 2.
    z_scale: mesh units per gray level.
    base: thickness under the lowest possible level (mesh units, > 0 for a solid).
    pixel_size: mesh units between neighbouring pixels.
    surface_only: only the top surface, z = z_scale·h (no base, walls, bottom).
    max_error: largest vertical deviation of the top surface from
      z_scale·h at any pixel, mesh units (the z of the export); 0 keeps the
      full grid.

  Returns:
    vertices [V, 3] float64 and faces [F, 3] int64 with outward normals;
    V = relief_vertex_count(H, W, surface_only) on the full grid.
  """
  height = np.asarray(height_gray, np.float64)
  if height.ndim != 2 or min(height.shape) < 2:
    raise ValueError(f"a relief needs a [H, W] height map with H, W >= 2, got {height.shape}")
  if not np.all(np.isfinite(height)):
    raise ValueError("height map contains NaN or Inf")
  if not (np.isfinite(max_error) and max_error >= 0):
    raise ValueError(f"max_error must be a finite number >= 0, got {max_error}")
  rows, cols = height.shape
  check_solid(height.shape, float(np.min(height)), float(np.max(height)), z_scale=z_scale,
              base=base, pixel_size=pixel_size, surface_only=surface_only)
  points, faces = surface_triangulation(height, max_error / z_scale)
  i, j = points[:, 0], points[:, 1]
  vertices = np.stack([pixel_size * j, pixel_size * (rows - 1 - i), z_scale * height[i, j]],
                      -1).astype(np.float64)
  if surface_only:
    _check_face_areas(vertices, faces, len(faces), pixel_size, base)
    return vertices, faces
  vertices[:, 2] += base
  ring = boundary_ring(points, rows, cols)
  b, top = len(ring), len(points)
  bottom = vertices[ring].copy()
  bottom[:, 2] = 0.0
  centre = np.array([[(cols - 1) * pixel_size / 2, (rows - 1) * pixel_size / 2, 0.0]])
  bottom_idx = top + np.arange(b)
  centre_idx = top + b
  nxt = np.roll(np.arange(b), -1)
  # The ring runs clockwise seen from +z (after the row flip). Wall quad
  # between ring[k] → ring[k+1] and its bottom copies, wound outwards.
  walls = np.concatenate([
      np.stack([ring, ring[nxt], bottom_idx], axis=-1),
      np.stack([ring[nxt], bottom_idx[nxt], bottom_idx], axis=-1)])
  floor = np.stack([np.full(b, centre_idx), bottom_idx, bottom_idx[nxt]], axis=-1)
  vertices = np.concatenate([vertices, bottom, centre])
  top_faces = len(faces)
  faces = np.concatenate([faces, walls, floor]).astype(np.int64)
  _check_face_areas(vertices, faces, top_faces, pixel_size, base, walls=len(walls))
  return vertices, faces


def check_solid(shape: tuple[int, int], lowest: float, highest: float, *, z_scale: float,
                base: float, pixel_size: float, surface_only: bool = False) -> None:
  """Refuses parameters whose relief of an [H, W] = `shape` map of heights in
  [lowest, highest] leaves float32 or has no solid (ReliefError naming the parameter).

  From the extents alone, in Python floats (an overflow is inf there, with no warning), so
  a front end can check before it makes the heights; :func:`relief_solid` checks again.
  """
  for name, value in (("z_scale", z_scale), ("base", base), ("pixel_size", pixel_size)):
    if not math.isfinite(value):
      raise ReliefError(name, value, "is not a finite number")
  if not z_scale > 0:
    raise ReliefError("z_scale", z_scale, "must be > 0")
  if not pixel_size > 0:
    raise ReliefError("pixel_size", pixel_size, "must be > 0")
  rows, cols = shape
  span = pixel_size * (max(rows, cols) - 1)
  if not span <= FLOAT32_MAX:
    raise ReliefError("pixel_size", pixel_size,
                      f"puts the {cols}x{rows} pixels' vertices up to {_beyond_float32(span)}")
  lift = z_scale * max(abs(lowest), abs(highest))
  if not lift <= FLOAT32_MAX:
    raise ReliefError("z_scale", z_scale, f"lifts heights of up to "
                      f"{max(abs(lowest), abs(highest)):g} levels to {_beyond_float32(lift)}")
  if surface_only:
    return
  floor = base + z_scale * lowest
  if floor <= 0:
    raise ReliefError("base", base, f"leaves no solid under the lowest point (z = {floor:g})")
  top = base + z_scale * highest
  if not top <= FLOAT32_MAX:
    raise ReliefError("base", base, f"puts the top of the solid at z = {_beyond_float32(top)}")


def _check_face_areas(vertices, faces, top_faces: int, pixel_size: float, base: float,
                      walls: int = 0) -> None:
  """Refuses a relief with faces of zero area in float32: in the top or floor, pixel_size is
  too small; in the walls (faces[top_faces:top_faces + walls]), the base is too thin."""
  zero = zero_area_faces(vertices, faces)
  if not zero.any():
    return
  count = (f"{int(zero.sum())} of the {len(faces)} faces would have zero area in float32, in "
           "which meshes are written")
  in_walls = zero[top_faces:top_faces + walls]
  if in_walls.any() and not zero[:top_faces].any() and not zero[top_faces + walls:].any():
    raise ReliefError("base", base, f"is too thin at the lowest border point: {count}")
  raise ReliefError("pixel_size", pixel_size, f"is too small: {count}")


def bilinear_sample(image, uv) -> np.ndarray:
  """Bilinear samples of image [H, W] at texture coordinates uv [V, 2] (u right, v up), [V]."""
  image = np.asarray(image, np.float64)
  uv = np.asarray(uv, np.float64)
  rows, cols = image.shape
  x = np.clip(uv[:, 0], 0.0, 1.0) * (cols - 1)
  y = (1.0 - np.clip(uv[:, 1], 0.0, 1.0)) * (rows - 1)
  j0 = np.clip(np.floor(x).astype(np.int64), 0, max(cols - 2, 0))
  i0 = np.clip(np.floor(y).astype(np.int64), 0, max(rows - 2, 0))
  j1, i1 = np.minimum(j0 + 1, cols - 1), np.minimum(i0 + 1, rows - 1)
  fx, fy = x - j0, y - i0
  top = image[i0, j0] * (1 - fx) + image[i0, j1] * fx
  low = image[i1, j0] * (1 - fx) + image[i1, j1] * fx
  return top * (1 - fy) + low * fy


def shared_vertex_normals(vertices, faces) -> np.ndarray:
  """Unit area-weighted vertex normals, pooled over vertices at the same position, [V, 3]."""
  vertices = np.asarray(vertices, np.float64)
  faces = np.asarray(faces)
  _, position_id = np.unique(vertices, axis=0, return_inverse=True)
  position_id = position_id.reshape(-1)
  area_normal = geometry.face_area_normals(vertices, faces)  # |·| = 2·area
  pooled = np.zeros((position_id.max() + 1, 3))
  for corner in range(3):
    np.add.at(pooled, position_id[faces[:, corner]], area_normal)
  normal = pooled[position_id]
  length = np.linalg.norm(normal, axis=-1, keepdims=True)
  return np.where(length > 0, normal / np.maximum(length, 1e-300), 0.0)


def displace(vertices, faces, uv, height_gray, *, amount: float = 1.0,
             subdivisions: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Displacement mapping of a base mesh by a height map through its UVs.

      p' = p + amount · h(u, v) / 255 · n(p)

  Args:
    vertices [V, 3], faces [F, 3], uv [V, 2]: the base mesh.
    height_gray: [H, W] finite heights in gray levels (255 = full amount).
    amount: displacement in mesh units of the white level 255.
    subdivisions: midpoint subdivision steps before displacing (×4 faces each).

  Returns:
    displaced vertices [V', 3], faces [F', 3], uv [V', 2].
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  height = np.asarray(height_gray, np.float64)
  if height.ndim != 2 or min(height.shape) < 2:
    raise ValueError(f"displacement needs a [H, W] height map with H, W >= 2, got {height.shape}")
  if not np.all(np.isfinite(height)):
    raise ValueError("height map contains NaN or Inf")
  vertices = np.asarray(vertices, np.float64)
  faces = np.asarray(faces, np.int64)
  uv = np.asarray(uv, np.float64)
  if uv.shape != (len(vertices), 2):
    raise ValueError(f"uv must be [V, 2] = [{len(vertices)}, 2], got {uv.shape}")
  _check_displacement_reach(vertices, uv, height, amount)
  for _ in range(int(subdivisions)):
    vertices, faces, attributes = trimesh.remesh.subdivide(
        vertices, faces, vertex_attributes={"uv": uv})
    uv = attributes["uv"]
  normal = shared_vertex_normals(vertices, faces)
  offset = amount * bilinear_sample(height, uv) / quantize.MAX_LEVEL_8BIT
  return vertices + offset[:, None] * normal, faces, uv


def _check_displacement_reach(vertices: np.ndarray, uv: np.ndarray, height: np.ndarray,
                              amount: float) -> None:
  """Refuses NaN/Inf UVs, and an amount that moves a vertex beyond float32 (Python floats)."""
  bad = ~np.all(np.isfinite(uv), axis=-1)
  if bad.any():
    raise ReliefError("uv", None, f"the UV (texture) coordinates of {int(bad.sum())} of the "
                      f"{len(uv)} vertices are NaN or Inf (the first: vertex {int(np.argmax(bad))})")
  extent = float(np.max(np.abs(vertices), initial=0.0))
  if not extent <= FLOAT32_MAX:
    raise ReliefError("vertices", None, f"the base mesh has coordinates up to "
                      f"{_beyond_float32(extent)}")
  if not math.isfinite(amount):
    raise ReliefError("amount", amount, "is not a finite number")
  deepest = float(np.max(np.abs(height)))
  reach = abs(amount) * (deepest / quantize.MAX_LEVEL_8BIT)
  if not extent + reach <= FLOAT32_MAX:
    raise ReliefError("amount", amount, f"moves vertices by up to {reach:g} (heights of up to "
                      f"{deepest:g} levels) from coordinates of up to {extent:g}, to "
                      f"{_beyond_float32(extent + reach)}")


# The estimate of faces_estimate triangulates ESTIMATE_CROPS² crops of ESTIMATE_CROP² pixels.
ESTIMATE_CROP, ESTIMATE_CROPS = 128, 4


def faces_estimate(height_gray: np.ndarray, max_error_gray: float) -> int:
  """About how many faces relief_solid(height_gray, max_error=max_error_gray·z) has.

  Exact for the full grid (max_error_gray 0: 2·(H − 1)·(W − 1) + 3·B, with
  B = 2·(H + W) − 4 border points, one wall quad and one floor triangle each)
  and for maps no larger than the sample; otherwise the top surface's
  triangles per grid cell in ESTIMATE_CROPS² crops of ESTIMATE_CROP² spread
  evenly over the map (surface_triangulation of each: its refinement
  is local), times the map's cells, plus 3·B. A crop's own border adds a few
  triangles, so the estimate leans high.
  """

  height = np.asarray(height_gray)
  rows, cols = height.shape
  if min(rows, cols) < 2:  # no relief (relief_solid says why)
    return 0
  border = 2 * (rows + cols) - 4
  cells = (rows - 1) * (cols - 1)
  if max_error_gray <= 0:
    return 2 * cells + 3 * border
  side = min(ESTIMATE_CROP, rows, cols)
  if rows * cols <= ESTIMATE_CROPS ** 2 * side ** 2:  # small: triangulate it whole
    points, faces = surface_triangulation(height, max_error_gray)
    return len(faces) + 3 * len(boundary_ring(points, rows, cols))
  starts = [np.linspace(0, n - side, ESTIMATE_CROPS).round().astype(int) for n in (rows, cols)]
  sampled = sum(len(surface_triangulation(height[r:r + side, c:c + side],
                                                 max_error_gray)[1])
                for r in starts[0] for c in starts[1])
  per_cell = sampled / (ESTIMATE_CROPS ** 2 * (side - 1) ** 2)
  return int(min(2 * cells, np.ceil(per_cell * cells))) + 3 * border


def fitting_max_error(height_gray: np.ndarray, z_scale: float, max_error: float,
                      max_triangles: int) -> float | None:
  """A max error (mesh z units, two significant digits) above `max_error` whose relief fits
  max_triangles by faces_estimate; None if none does (the walls alone exceed it).

  Bisects log(max error) between `max_error` (or DEFAULT_MAX_ERROR_LEVELS·z if smaller) and
  the map's height range (a flat top: two triangles a crop) in six steps: within 13% of the
  smallest that fits for a range of 0.1..255 levels.
  """

  height = np.asarray(height_gray)
  rows, cols = height.shape
  if 3 * (2 * (rows + cols) - 4) + 2 > max_triangles:
    return None
  low = max(max_error, DEFAULT_MAX_ERROR_LEVELS * z_scale) / z_scale  # gray levels
  high = max(float(np.ptp(height)), 2.0 * low)
  if faces_estimate(height, low) <= max_triangles:
    high = low
  else:
    for _ in range(6):
      middle = float(np.sqrt(low * high))
      low, high = (low, middle) if faces_estimate(height, middle) <= max_triangles else (
          middle, high)
  step = 10.0 ** (np.floor(np.log10(high * z_scale)) - 1)
  return float(np.ceil(high * z_scale / step) * step)
