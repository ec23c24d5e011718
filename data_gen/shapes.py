"""Shape sources for the scenes: a folder of real meshes, or procedural families.

Both sources implement :class:`ShapeSource`. A scene never stores a mesh, only
a JSON-able *spec* that rebuilds it exactly:

  * ``{"kind": "file", "path": "chair/train/chair_0001.off"}`` (relative to
    the folder), built by :meth:`MeshFolder.build`;
  * ``{"kind": "procedural", "family": "torus", "params": {...}}``, built by
    :meth:`ProceduralShapes.build`.

Every built shape is a :class:`Shape`: float64 vertices [V, 3], int64 faces
[F, 3] and per-vertex normals [V, 3], centred on its bounding-box centre and
scaled so that the farthest vertex lies at distance 1 (the unit bounding
sphere). Vertex normals are area-weighted, with vertices split where the
dihedral angle exceeds ``CREASE_ANGLE_RAD`` so that CAD edges stay sharp
and smooth surfaces stay smooth.

A shape that cannot be used (unreadable file, no triangles, non-finite or
degenerate geometry) raises :class:`MeshError`, whose message starts with
the file name; nothing unchecked is handed to mitsuba.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from gdc_jax.files import atomic
from gdc_jax.files import formats

# Dihedral angle above which an edge is shaded sharp (vertices split).
CREASE_ANGLE_RAD = math.radians(35.0)

# Files in a ModelNet-style folder: <class>/{train,test}/*.off, or any mix.
MESH_SUFFIXES = tuple(s.lower() for s in formats.MESH_EXTENSIONS)


# trimesh's winding repair is per connected body and slow for meshes made of
# thousands of loose pieces (some ModelNet CAD models); those are left as
# they are: the renderer shows back faces as front faces anyway.
MAX_BODIES_TO_REPAIR = 64


def _count_bodies(mesh) -> int:
  """Connected components of the face-adjacency graph (isolated faces count)."""
  import scipy.sparse  # pylint: disable=g-import-not-at-top
  import scipy.sparse.csgraph  # pylint: disable=g-import-not-at-top

  adjacency = np.asarray(mesh.face_adjacency)
  n = len(mesh.faces)
  graph = scipy.sparse.coo_matrix((np.ones(len(adjacency)), (adjacency[:, 0], adjacency[:, 1])),
                                  shape=(n, n)) if len(adjacency) else scipy.sparse.coo_matrix((n, n))
  return int(scipy.sparse.csgraph.connected_components(graph, directed=False)[0])


class MeshError(atomic.FormatError):
  """A mesh that cannot be rendered; the message names the file or family."""


@dataclasses.dataclass(frozen=True)
class Shape:
  """A triangle mesh normalized to the unit bounding sphere.

  Attributes:
    vertices: [V, 3] float64, centred at the bounding-box centre, max ‖v‖ = 1.
    faces: [F, 3] int64 vertex indices, counter-clockwise seen from outside.
    normals: [V, 3] float64 unit vertex normals (split at creases).
    label: the file path or the family name, for messages.
  """
  vertices: np.ndarray
  faces: np.ndarray
  normals: np.ndarray
  label: str


def shape_from_arrays(vertices, faces, label: str, fix_winding: bool = True) -> Shape:
  """Checks, cleans, normalizes and shades a raw triangle mesh.

  Drops degenerate (zero-area) and out-of-range faces, makes the winding
  consistent (trimesh.repair.fix_normals) so that shading normals face
  outwards (for meshes of at most MAX_BODIES_TO_REPAIR pieces), normalizes to the unit bounding sphere and computes crease-aware
  vertex normals.

  Raises:
    MeshError: no faces, non-finite coordinates, or a degenerate extent.
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  vertices = np.asarray(vertices, np.float64)
  faces = np.asarray(faces)
  if vertices.ndim != 2 or vertices.shape[-1] != 3 or len(vertices) == 0:
    raise MeshError(f"{label}: mesh has no vertices")
  if faces.ndim != 2 or faces.shape[-1] != 3 or len(faces) == 0:
    raise MeshError(f"{label}: mesh has no triangles")
  if not np.all(np.isfinite(vertices)):
    raise MeshError(f"{label}: mesh has non-finite vertex coordinates")
  faces = faces.astype(np.int64)
  faces = faces[np.all((faces >= 0) & (faces < len(vertices)), axis=1)]
  if len(faces) == 0:
    raise MeshError(f"{label}: every face indexes a missing vertex")
  lo, hi = vertices[faces].reshape(-1, 3).min(0), vertices[faces].reshape(-1, 3).max(0)
  extent = float(np.max(hi - lo))
  if not extent > 0.0:
    raise MeshError(f"{label}: mesh has zero extent (all vertices coincide)")
  vertices = (vertices - 0.5 * (lo + hi)) / extent  # well-scaled before area tests.
  mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
  area_ok = mesh.area_faces > 1e-14
  if not np.any(area_ok):
    raise MeshError(f"{label}: every triangle has zero area")
  mesh.update_faces(area_ok)
  mesh.merge_vertices()  # STL and some OBJ files repeat vertices per face.
  mesh.remove_unreferenced_vertices()
  if fix_winding and _count_bodies(mesh) <= MAX_BODIES_TO_REPAIR:
    trimesh.repair.fix_normals(mesh)
  vertices = mesh.vertices / np.max(np.linalg.norm(mesh.vertices, axis=1))
  mesh = trimesh.Trimesh(vertices=vertices, faces=mesh.faces, process=False)
  shaded = trimesh.graph.smooth_shade(mesh, angle=CREASE_ANGLE_RAD, facet_minarea=None)
  normals = np.asarray(shaded.vertex_normals, np.float64)
  if not np.all(np.isfinite(normals)):
    raise MeshError(f"{label}: could not compute vertex normals")
  return Shape(np.asarray(shaded.vertices, np.float64), np.asarray(shaded.faces, np.int64),
               normals, label)


class ShapeSource(Protocol):
  """Where scene objects come from: draws specs, builds shapes from specs."""

  def sample_spec(self, rng: np.random.Generator, held_out: bool = False) -> dict[str, Any]:
    """A JSON-able spec of one object; `held_out` draws from the test pool."""
    ...

  def build(self, spec: dict[str, Any]) -> Shape:
    """The shape of a spec (deterministic); raises MeshError if unusable."""
    ...

  def describe(self) -> dict[str, Any]:
    """JSON-able identity of the source (for records and the manifest)."""
    ...


# ----------------------------------------------------------------------------
# Real meshes

# The held-out rule for folders without their own train/test structure: a file
# is a test mesh iff sha256(HOLDOUT_SALT + relative path) (first 4 bytes, big
# endian) mod 100 < HOLDOUT_PERCENT. Never change these: it would move test
# meshes into training. The salt was picked once, the first of
# "gdc_jax.holdout.v0:".."v399:" whose test part of ../shared/data/meshes is
# about 20% (21 of 109) and mixes its categories like the whole folder (scans,
# characters, CAD parts, ModelNet, animals); see tests/test_shapes.py.
HOLDOUT_SALT = "gdc_jax.holdout.v0:"
HOLDOUT_PERCENT = 20


def holdout_split(relative_path: str) -> str:
  """'test' or 'train' for a mesh file, from a hash of its path relative to the folder.

  The path is taken in POSIX form ('a/b.obj'), so the split does not depend on
  the platform, the folder's location, the other files or their order.
  """
  digest = hashlib.sha256((HOLDOUT_SALT + Path(relative_path).as_posix()).encode("utf-8")).digest()
  return "test" if int.from_bytes(digest[:4], "big") % 100 < HOLDOUT_PERCENT else "train"


def split_mesh_files(files: list[str]) -> tuple[list[str], list[str], str]:
  """(train, test, rule) for relative mesh paths.

  A folder with its own split (a 'test' directory anywhere in a path, as in
  ModelNet's <class>/{train,test}/) keeps it (rule 'folders'): that split is
  the dataset's published one. Otherwise holdout_split decides (rule 'hash').
  """
  in_test = ["test" in Path(f).parts[:-1] for f in files]
  if any(in_test):
    return ([f for f, t in zip(files, in_test) if not t], [f for f, t in zip(files, in_test) if t],
            "folders")
  split = [holdout_split(f) for f in files]
  return ([f for f, s in zip(files, split) if s == "train"],
          [f for f, s in zip(files, split) if s == "test"], "hash")


class MeshFolder:
  """Meshes under a folder: ModelNet layout (<class>/{train,test}/*.off) or any tree.

  Training scenes draw from the train pool, test scenes (`held_out`) from the
  test pool (split_mesh_files: a ``test`` folder when the tree has one, else
  the path hash of holdout_split), so test objects never appear in training
  scenes. A folder too small to have both pools (a few files) uses its one
  pool for both, with a warning; describe() records `disjoint`.

  `subset` restricts the folder to one pool ('train' or 'test': both kinds of
  scene then draw from it) or keeps both ('all').

  `skip_bad`: a file that fails to load is logged and replaced by the next
  file of the same pool (deterministically) instead of raising.
  """

  CACHE_SIZE = 16

  SUBSETS = ("all", "train", "test")

  def __init__(self, root: str | Path, skip_bad: bool = False, subset: str = "all"):
    from absl import logging  # pylint: disable=g-import-not-at-top

    self.root = Path(root)
    if not self.root.is_dir():
      raise MeshError(f"{self.root}: mesh folder does not exist")
    if subset not in self.SUBSETS:
      raise ValueError(f"MeshFolder subset {subset!r}; use one of {self.SUBSETS}")
    files = sorted(p.relative_to(self.root).as_posix() for p in self.root.rglob("*")
                   if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    if not files:
      raise MeshError(f"{self.root}: no mesh files ({', '.join(MESH_SUFFIXES)}) found")
    self.train_files, self.test_files, self.split_rule = split_mesh_files(files)
    if subset != "all":
      chosen = self.train_files if subset == "train" else self.test_files
      if not chosen:
        raise MeshError(f"{self.root}: no {subset} meshes ({self.split_rule} split of {len(files)} files)")
      self.train_files = self.test_files = list(chosen)
    self.subset = subset
    self.disjoint = bool(self.train_files) and bool(self.test_files) and subset == "all"
    if not (self.train_files and self.test_files):
      logging.warning("%s: %d mesh files give no %s meshes; both kinds of scene use the same %d",
                      self.root, len(files), "train" if not self.train_files else "test", len(files))
      self.train_files = self.test_files = files
    self.skip_bad = skip_bad
    self._bad: set[str] = set()
    self._cache: dict[str, Shape] = {}

  def describe(self) -> dict[str, Any]:
    """JSON-able identity of the folder: root, file counts, the split and held-out rules."""
    return {"kind": "mesh_folder", "root": str(self.root), "train_files": len(self.train_files),
            "test_files": len(self.test_files), "split_rule": self.split_rule,
            "holdout": f"sha256({HOLDOUT_SALT!r} + path) % 100 < {HOLDOUT_PERCENT}",
            "subset": self.subset, "disjoint": self.disjoint}

  def sample_spec(self, rng: np.random.Generator, held_out: bool = False) -> dict[str, Any]:
    """A file spec {'kind': 'file', 'path', 'held_out'}: a random mesh of the test or train pool."""
    pool = self.test_files if held_out else self.train_files
    return {"kind": "file", "path": pool[int(rng.integers(len(pool)))], "held_out": held_out}

  def load(self, relpath: str) -> Shape:
    """Loads one file (relative to the root) as a Shape; raises MeshError naming it.

    The last CACHE_SIZE shapes are kept: scenes reuse meshes.
    """
    if relpath in self._cache:
      return self._cache[relpath]
    path = self.root / relpath
    try:
      mesh = formats.read_mesh(path)
    except atomic.FormatError as e:
      raise MeshError(str(e)) from e
    shape = shape_from_arrays(mesh.vertices, mesh.faces, label=str(path))
    if len(self._cache) >= self.CACHE_SIZE:
      self._cache.pop(next(iter(self._cache)))
    self._cache[relpath] = shape
    return shape

  def build(self, spec: dict[str, Any]) -> Shape:
    """Builds a file spec; with skip_bad, walks the pool until a file loads."""
    from absl import logging  # pylint: disable=g-import-not-at-top

    if spec.get("kind") != "file":
      raise MeshError(f"{self.root}: not a file spec: {spec}")
    if not self.skip_bad:
      return self.load(spec["path"])
    pool = self.test_files if spec.get("held_out") else self.train_files
    start = pool.index(spec["path"]) if spec["path"] in pool else 0
    errors = []
    for k in range(len(pool)):
      relpath = pool[(start + k) % len(pool)]
      if relpath in self._bad:
        continue
      try:
        return self.load(relpath)
      except MeshError as e:
        self._bad.add(relpath)
        errors.append(str(e))
        logging.warning("skipping bad mesh: %s", e)
    raise MeshError(f"{self.root}: no usable mesh in the pool ({'; '.join(errors[:3])})")

  def resolved_path(self, spec: dict[str, Any]) -> str:
    """The file that `build(spec)` actually used (differs only when skipping bad files)."""
    if not self.skip_bad or spec["path"] not in self._bad:
      return spec["path"]
    pool = self.test_files if spec.get("held_out") else self.train_files
    start = pool.index(spec["path"])
    for k in range(len(pool)):
      relpath = pool[(start + k) % len(pool)]
      if relpath not in self._bad:
        return relpath
    return spec["path"]


# ----------------------------------------------------------------------------
# Procedural shapes


def _lat_long_mesh(point_fn, n_lat: int, n_lon: int):
  """A closed genus-0 mesh from a map (η, ω) → xyz with poles at η = ±π/2.

  η ∈ (−π/2, π/2) gives `n_lat` − 2 rings of `n_lon` vertices, ω ∈ [−π, π);
  the two poles are single vertices (no degenerate triangles).
  """
  eta = np.linspace(-np.pi / 2, np.pi / 2, n_lat)[1:-1]
  omega = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
  ee, ww = np.meshgrid(eta, omega, indexing="ij")
  rings = point_fn(ee, ww).reshape(-1, 3)
  south = point_fn(np.array([-np.pi / 2]), np.array([0.0])).reshape(1, 3)
  north = point_fn(np.array([np.pi / 2]), np.array([0.0])).reshape(1, 3)
  vertices = np.concatenate([rings, south, north])
  n_rings = n_lat - 2
  idx = np.arange(n_rings * n_lon).reshape(n_rings, n_lon)
  nxt = np.roll(idx, -1, axis=1)
  quads_a = np.stack([idx[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3)
  quads_b = np.stack([idx[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3)
  s, n = n_rings * n_lon, n_rings * n_lon + 1
  cap_s = np.stack([np.full(n_lon, s), nxt[0], idx[0]], -1)
  cap_n = np.stack([np.full(n_lon, n), idx[-1], nxt[-1]], -1)
  return vertices, np.concatenate([quads_a, quads_b, cap_s, cap_n])


def _revolution_mesh(radius, z, n_lon: int):
  """Surface of revolution of a profile (r_k, z_k), k = 0..K−1, about the z axis.

  r_0 = r_{K−1} = 0 are the poles; a repeated z at a pole gives a flat cap.
  """
  radius, z = np.asarray(radius, np.float64), np.asarray(z, np.float64)
  k = np.arange(len(radius))

  def point(eta, omega):
    # η indexes the profile linearly: η = −π/2 + π k/(K−1).
    t = (np.asarray(eta) + np.pi / 2) / np.pi * (len(radius) - 1)
    r = np.interp(t, k, radius)
    zz = np.interp(t, k, z)
    return np.stack([r * np.cos(omega), r * np.sin(omega), zz], -1)

  return _lat_long_mesh(point, len(radius), n_lon)


def _signed_pow(base, exponent):
  return np.sign(base) * np.abs(base) ** exponent


def _ellipsoid(rng, res):
  radii = rng.uniform(0.4, 1.0, 3)
  params = {"radii": radii.tolist()}
  return params


def _build_ellipsoid(p, res):
  a = np.asarray(p["radii"])
  return _lat_long_mesh(lambda e, w: np.stack(
      [a[0] * np.cos(e) * np.cos(w), a[1] * np.cos(e) * np.sin(w), a[2] * np.sin(e)], -1),
      res, 2 * res)


def _superquadric(rng, res):
  return {"radii": rng.uniform(0.5, 1.0, 3).tolist(), "e1": float(rng.uniform(0.25, 2.0)),
          "e2": float(rng.uniform(0.25, 2.0))}


def _build_superquadric(p, res):
  """Superellipsoid x = a₁ C(η)^ε₁ C(ω)^ε₂, y = a₂ C(η)^ε₁ S(ω)^ε₂, z = a₃ S(η)^ε₁."""
  a, e1, e2 = np.asarray(p["radii"]), p["e1"], p["e2"]

  def point(e, w):
    ce, se = _signed_pow(np.cos(e), e1), _signed_pow(np.sin(e), e1)
    return np.stack([a[0] * ce * _signed_pow(np.cos(w), e2),
                     a[1] * ce * _signed_pow(np.sin(w), e2), a[2] * se], -1)

  return _lat_long_mesh(point, 2 * res, 2 * res)


def _torus_grid_faces(n_u: int, n_v: int) -> np.ndarray:
  """Triangles of an n_u × n_v grid of vertices that wraps in both directions (a torus)."""
  idx = np.arange(n_u * n_v).reshape(n_u, n_v)
  iu, iv = np.roll(idx, -1, 0), np.roll(idx, -1, 1)
  iuv = np.roll(iu, -1, 1)
  return np.concatenate([np.stack([idx, iu, iuv], -1).reshape(-1, 3),
                         np.stack([idx, iuv, iv], -1).reshape(-1, 3)])


def _torus(rng, res):
  major = float(rng.uniform(0.6, 1.0))
  return {"major": major, "minor": float(rng.uniform(0.15, 0.45) * major),
          "squash": float(rng.uniform(0.5, 1.0))}


def _build_torus(p, res):
  """(R + r cos v) (cos u, sin u), z = s r sin v, on a periodic grid."""
  n_u, n_v = 2 * res, res
  u = np.linspace(0, 2 * np.pi, n_u, endpoint=False)
  v = np.linspace(0, 2 * np.pi, n_v, endpoint=False)
  uu, vv = np.meshgrid(u, v, indexing="ij")
  ring = p["major"] + p["minor"] * np.cos(vv)
  vertices = np.stack([ring * np.cos(uu), ring * np.sin(uu),
                       p["squash"] * p["minor"] * np.sin(vv)], -1).reshape(-1, 3)
  return vertices, _torus_grid_faces(n_u, n_v)


def _bevelled_box(rng, res):
  half = rng.uniform(0.3, 1.0, 3)
  return {"half_extents": half.tolist(), "bevel": float(rng.uniform(0.05, 0.4) * half.min()),
          "segments": int(rng.integers(0, 3))}


def _build_bevelled_box(p, res):
  """Convex hull of the inner box corners ⊕ a sphere of radius `bevel` (icosphere of `segments`)."""
  import trimesh  # pylint: disable=g-import-not-at-top

  half, bevel = np.asarray(p["half_extents"]), p["bevel"]
  core = np.maximum(half - bevel, 1e-3)
  corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * core
  ball = trimesh.creation.icosphere(subdivisions=p["segments"], radius=bevel).vertices
  hull = trimesh.convex.convex_hull((corners[:, None, :] + ball[None]).reshape(-1, 3))
  return hull.vertices, hull.faces


def _cylinder_cone(rng, res):
  r0 = float(rng.uniform(0.3, 1.0))
  top = float(rng.choice([0.0, rng.uniform(0.0, 1.2)]) * r0)
  return {"bottom_radius": r0, "top_radius": top, "height": float(rng.uniform(0.6, 2.0))}


def _build_cylinder_cone(p, res):
  """Frustum of radii (r₀, r₁) and height h with flat caps (a cone when r₁ = 0)."""
  h, r0, r1 = p["height"], p["bottom_radius"], p["top_radius"]
  n = max(res // 4, 3)
  side_r = np.linspace(r0, r1, n)
  side_z = np.linspace(-h / 2, h / 2, n)
  cap0 = np.linspace(0, r0, n, endpoint=False)
  radius = np.concatenate([cap0, side_r, np.linspace(r1, 0, n)[1:]]) if r1 > 0 else np.concatenate(
      [cap0, side_r])
  z = np.concatenate([np.full(n, -h / 2), side_z, np.full(n - 1, h / 2)]) if r1 > 0 else np.concatenate(
      [np.full(n, -h / 2), side_z])
  return _revolution_mesh(radius, z, 2 * res)


def _vase(rng, res):
  return {"height": float(rng.uniform(1.0, 2.0)), "base_radius": float(rng.uniform(0.25, 0.5)),
          "amplitudes": rng.uniform(0.0, 0.25, 3).tolist(),
          "frequencies": rng.uniform(0.5, 2.5, 3).tolist(),
          "phases": rng.uniform(0, 2 * np.pi, 3).tolist()}


def _build_vase(p, res):
  """Revolution of r(t) = r₀ + Σ aₖ sin(2π fₖ t + φₖ), t ∈ [0, 1], with flat base and top."""
  n = 2 * res
  t = np.linspace(0, 1, n)
  r = p["base_radius"] + sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in
                             zip(p["amplitudes"], p["frequencies"], p["phases"]))
  r = np.maximum(r, 0.08)
  z = (t - 0.5) * p["height"]
  radius = np.concatenate([[0.0, 0.5 * r[0]], r, [0.5 * r[-1], 0.0]])
  z = np.concatenate([[z[0], z[0]], z, [z[-1], z[-1]]])
  return _revolution_mesh(radius, z, 2 * res)


def _extruded_polygon(rng, res):
  n = int(rng.integers(3, 10))
  return {"radii": rng.uniform(0.4, 1.0, n).tolist(), "star": bool(rng.random() < 0.5),
          "inner": float(rng.uniform(0.35, 0.7)), "depth": float(rng.uniform(0.15, 0.8)),
          "twist": float(rng.uniform(0, 2 * np.pi))}


def _build_extruded_polygon(p, res):
  """Prism over a star-shaped polygon (fan-triangulated caps, sharp side edges)."""
  radii = np.asarray(p["radii"])
  if p["star"]:  # alternate outer and inner vertices.
    radii = np.stack([radii, radii * p["inner"]], -1).reshape(-1)
  n = len(radii)
  angle = p["twist"] + np.linspace(0, 2 * np.pi, n, endpoint=False)
  ring = np.stack([radii * np.cos(angle), radii * np.sin(angle)], -1)
  d = p["depth"] / 2
  bottom = np.concatenate([ring, np.full((n, 1), -d)], 1)
  top = np.concatenate([ring, np.full((n, 1), d)], 1)
  vertices = np.concatenate([bottom, top, [[0, 0, -d], [0, 0, d]]])
  i = np.arange(n)
  j = (i + 1) % n
  cb, ct = 2 * n, 2 * n + 1
  faces = np.concatenate([
      np.stack([np.full(n, cb), j, i], -1),          # bottom cap, facing −z
      np.stack([np.full(n, ct), n + i, n + j], -1),  # top cap, facing +z
      np.stack([i, j, n + j], -1), np.stack([i, n + j, n + i], -1)])
  return vertices, faces


def _blob(rng, res):
  k = 6
  dirs = rng.normal(size=(k, 3))
  return {"directions": (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).tolist(),
          "frequencies": rng.uniform(1.0, 4.0, k).tolist(),
          "amplitudes": (rng.uniform(0.02, 0.12, k)).tolist(),
          "phases": rng.uniform(0, 2 * np.pi, k).tolist()}


def _build_blob(p, res):
  """Unit sphere displaced radially: r(d) = 1 + Σ aₖ sin(fₖ π dₖ·d + φₖ)."""
  dirs, freq = np.asarray(p["directions"]), np.asarray(p["frequencies"])
  amp, phase = np.asarray(p["amplitudes"]), np.asarray(p["phases"])

  def point(e, w):
    d = np.stack([np.cos(e) * np.cos(w), np.cos(e) * np.sin(w), np.sin(e)], -1)
    r = 1.0 + np.sum(amp * np.sin(freq * np.pi * (d @ dirs.T) + phase), axis=-1)
    return d * r[..., None]

  return _lat_long_mesh(point, 2 * res, 2 * res)


def _torus_knot(rng, res):
  p, q = [(2, 3), (3, 2), (2, 5), (3, 4)][int(rng.integers(4))]
  return {"p": p, "q": q, "tube": float(rng.uniform(0.12, 0.25))}


def _build_torus_knot(prm, res):
  """Tube of radius `tube` around the (p, q) torus knot, with a rotation-minimizing-ish frame."""
  p, q, tube = prm["p"], prm["q"], prm["tube"]
  n_u, n_v = 8 * res, max(res // 2, 6)
  t = np.linspace(0, 2 * np.pi, n_u, endpoint=False)

  def curve(t):
    r = 2 + np.cos(q * t)
    return np.stack([r * np.cos(p * t), r * np.sin(p * t), -np.sin(q * t)], -1) / 3.0

  c = curve(t)
  tangent = curve(t + 1e-4) - curve(t - 1e-4)
  tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
  normal = np.cross(tangent, c)  # the curve never passes through the origin.
  normal /= np.linalg.norm(normal, axis=1, keepdims=True)
  binormal = np.cross(tangent, normal)
  v = np.linspace(0, 2 * np.pi, n_v, endpoint=False)
  vertices = (c[:, None] + tube * (np.cos(v)[None, :, None] * normal[:, None]
                                   + np.sin(v)[None, :, None] * binormal[:, None])).reshape(-1, 3)
  return vertices, _torus_grid_faces(n_u, n_v)


# family name → (parameter sampler, builder); builders take (params, resolution).
FAMILIES = {
    "ellipsoid": (_ellipsoid, _build_ellipsoid),
    "torus": (_torus, _build_torus),
    "bevelled_box": (_bevelled_box, _build_bevelled_box),
    "cylinder_cone": (_cylinder_cone, _build_cylinder_cone),
    "superquadric": (_superquadric, _build_superquadric),
    "vase": (_vase, _build_vase),
    "extruded_polygon": (_extruded_polygon, _build_extruded_polygon),
    "blob": (_blob, _build_blob),
    "torus_knot": (_torus_knot, _build_torus_knot),
}


class ProceduralShapes:
  """Built-in shape families with random parameters; no files needed.

  Every draw is a new object (continuous parameters), so the held-out pool
  for test scenes is the same families drawn from a separate random stream
  (the caller's); `held_out` is recorded only.

  Args:
    families: names from FAMILIES (default all).
    mesh_resolution: tessellation density (about 2·res segments around).
  """

  def __init__(self, families: tuple[str, ...] | None = None, mesh_resolution: int = 48):
    self.families = tuple(families or FAMILIES)
    unknown = [f for f in self.families if f not in FAMILIES]
    if unknown:
      raise ValueError(f"unknown procedural families {unknown}; known: {sorted(FAMILIES)}")
    self.mesh_resolution = int(mesh_resolution)

  def describe(self) -> dict[str, Any]:
    """JSON-able identity of the source: its families and mesh resolution."""
    return {"kind": "procedural", "families": list(self.families),
            "mesh_resolution": self.mesh_resolution}

  def sample_spec(self, rng: np.random.Generator, held_out: bool = False) -> dict[str, Any]:
    """A procedural spec: a random family and its drawn parameters (the same for both pools)."""
    family = self.families[int(rng.integers(len(self.families)))]
    params = FAMILIES[family][0](rng, self.mesh_resolution)
    return {"kind": "procedural", "family": family, "params": params, "held_out": held_out}

  def build(self, spec: dict[str, Any]) -> Shape:
    """The mesh of a procedural spec (deterministic); raises MeshError for an unknown family."""
    family = spec["family"]
    if family not in FAMILIES:
      raise MeshError(f"procedural:{family}: unknown family")
    vertices, faces = FAMILIES[family][1](spec["params"], self.mesh_resolution)
    return shape_from_arrays(vertices, faces, label=f"procedural:{family}")


def make_source(mesh_dir: str | None, skip_bad_meshes: bool = False,
                mesh_resolution: int = 48) -> ShapeSource:
  """A MeshFolder when `mesh_dir` is given, else the procedural families."""
  if mesh_dir:
    return MeshFolder(mesh_dir, skip_bad=skip_bad_meshes)
  return ProceduralShapes(mesh_resolution=mesh_resolution)
