"""Normal images of posed meshes with mitsuba 3 (orthographic, `aov` integrator).

Per pixel, with a box reconstruction filter and `spp` stratified samples, the
film averages over the pixel's footprint (misses count as 0):

  coverage c = mean(hit)                          (the `albedo` AOV of a white
                                                   diffuse BSDF: exactly 1 on hits)
  N = mean(hit · n_world)                         (`sh_normal` AOV, world space)
  T = mean(hit · t)                               (`depth` AOV, distance along the ray)

so that the normal of the covered part is n = N/‖N‖ and its depth t = T/c.
World normals go to the camera frame used by the height maps
(gdc_jax.core.geometry): x along image columns (right), y along image rows (down),
z towards the viewer:

  n_cam = (n·right, −n·up, −n·forward).

A normal facing away from the camera (n_cam,z < 0: a back face of an open or
badly wound mesh) is negated, which is what a two-sided surface would show.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from data_gen import scene as scene_lib
from data_gen import shapes as shapes_lib
from gdc_jax import errors as errors_lib

PREFERRED_VARIANTS = ("llvm_ad_rgb", "scalar_rgb")
_AOVS = "cov:albedo,nrm:sh_normal,dep:depth"


@dataclasses.dataclass(frozen=True)
class NormalImage:
  """A rendered view.

  Attributes:
    normals: [H, W, 3] float32 unit camera-space normals (x right, y down,
      z to the viewer); (0, 0, 1) where nothing was hit.
    coverage: [H, W] float32 fraction of the pixel covered by geometry.
    depth: [H, W] float32 distance from the image plane in world units
      (0 where nothing was hit).
    pixel_size: world units per pixel.
  """
  normals: np.ndarray
  coverage: np.ndarray
  depth: np.ndarray
  pixel_size: float


class MitsubaMissing(errors_lib.UserError, ImportError):
  """mitsuba (the `data` extra) is not installed; str() says how to install it."""


def _mitsuba():
  """The mitsuba module, imported at the first render (an optional extra, slow to import)."""
  try:
    import mitsuba  # pylint: disable=g-import-not-at-top  (the `data` extra; slow to import)
  except ModuleNotFoundError as e:
    if e.name not in ("mitsuba", "drjit"):
      raise
    raise MitsubaMissing(f"{e.name}: not installed; data_gen renders with mitsuba: "
                         "pip install 'gdc_jax[data]' (in a checkout: pip install -e '.[data]')") from e
  return mitsuba


def select_variant(preferred: Sequence[str] = PREFERRED_VARIANTS) -> str:
  """Sets the first mitsuba variant that loads and renders; logs a fallback."""
  from absl import logging  # pylint: disable=g-import-not-at-top

  mi = _mitsuba()

  current = mi.variant()
  if current in preferred[:1]:
    return current
  errors = []
  for name in preferred:
    try:
      mi.set_variant(name)
      mi.load_dict({"type": "scene"})  # fails here when the LLVM backend is missing.
    except Exception as e:  # pylint: disable=broad-except
      errors.append(f"{name}: {e}")
      continue
    if errors:
      logging.warning("mitsuba variant %s unavailable (%s); using %s",
                      preferred[0], "; ".join(errors), name)
    return name
  raise RuntimeError(f"no usable mitsuba variant: {'; '.join(errors)}")


def _mi_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray):
  """A mitsuba Mesh written from numpy arrays (positions, faces, vertex normals)."""
  mi = _mitsuba()

  mesh = mi.Mesh(name, len(vertices), len(faces), has_vertex_normals=True,
                 props=_white_bsdf_props())
  params = mi.traverse(mesh)
  params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
  params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
  params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
  params.update()
  return mesh


def _white_bsdf_props():
  mi = _mitsuba()

  props = mi.Properties()
  props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}})
  return props


@dataclasses.dataclass
class PosedScene:
  """The posed meshes of a scene, in world coordinates, ready to render."""
  meshes: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (vertices, faces, normals)
  labels: list[str]

  @property
  def points(self) -> np.ndarray:
    """Every vertex of the scene, [V, 3] in world coordinates (to frame the views)."""
    return np.concatenate([v for v, _, _ in self.meshes])


def pose_scene(source: shapes_lib.ShapeSource, scene: dict[str, Any]) -> PosedScene:
  """Builds every object's shape from its spec and poses it (raises MeshError)."""
  meshes, labels = [], []
  for obj in scene["objects"]:
    shape = source.build(obj["spec"])
    meshes.append((scene_lib.pose_vertices(shape.vertices, obj), shape.faces,
                   scene_lib.pose_normals(shape.normals, obj)))
    labels.append(shape.label)
  return PosedScene(meshes, labels)


class Renderer:
  """Renders views of one posed scene (the mitsuba scene is built once)."""

  def __init__(self, posed: PosedScene, variant: str | None = None):
    mi = _mitsuba()

    self.variant = variant or select_variant()
    scene_dict = {"type": "scene", "integrator": {"type": "aov", "aovs": _AOVS}}
    for k, (vertices, faces, normals) in enumerate(posed.meshes):
      scene_dict[f"object_{k}"] = _mi_mesh(f"object_{k}", vertices, faces, normals)
    self._mi = mi
    self.scene = mi.load_dict(scene_dict)

  def render(self, camera: dict[str, Any], resolution: int, spp: int, seed: int = 0) -> NormalImage:
    """Renders one orthographic view [resolution²] with `spp` samples per pixel.

    `camera` is :func:`data_gen.scene.frame_camera`'s dict. `spp` is rounded
    up to a perfect square (stratified sampler).
    """
    mi = self._mi
    side = int(np.ceil(np.sqrt(max(int(spp), 1))))
    half = float(camera["half_extent"])
    to_world = (mi.ScalarTransform4f().look_at(origin=camera["origin"], target=camera["target"],
                                               up=camera["up"])
                @ mi.ScalarTransform4f().scale([half, half, 1.0]))
    sensor = mi.load_dict({
        "type": "orthographic", "to_world": to_world, "near_clip": 1e-4, "far_clip": 1e4,
        "film": {"type": "hdrfilm", "width": int(resolution), "height": int(resolution),
                 "rfilter": {"type": "box"}, "pixel_format": "rgb",
                 "sample_border": False},
        "sampler": {"type": "stratified", "sample_count": side * side, "jitter": True},
    })
    mi.render(self.scene, sensor=sensor, spp=side * side, seed=int(seed))
    bitmap = sensor.film().bitmap()
    names = [field.name for field in bitmap.struct_()]
    data = np.array(bitmap, copy=True)
    channel = lambda n: data[..., names.index(n)].astype(np.float64)  # pylint: disable=unnecessary-lambda-assignment
    coverage = channel("cov.R")
    normal_sum = np.stack([channel("nrm.X"), channel("nrm.Y"), channel("nrm.Z")], -1)
    # Degenerate faces of a mesh (zero area) give NaN normals: such pixels are
    # no hit, so they neither poison the integration nor count as relief.
    unusable = ~np.all(np.isfinite(normal_sum), -1) | ~np.isfinite(coverage)
    normal_sum = np.where(unusable[..., None], 0.0, normal_sum)
    coverage = np.where(unusable, 0.0, coverage)
    right, up, forward = scene_lib.camera_axes(camera)
    n_cam = np.stack([normal_sum @ right, -(normal_sum @ up), -(normal_sum @ forward)], -1)
    n_cam = np.where(n_cam[..., 2:] < 0, -n_cam, n_cam)
    length = np.linalg.norm(n_cam, axis=-1, keepdims=True)
    hit = (coverage > 0) & (length[..., 0] > 1e-8)
    n_cam = np.where(hit[..., None], n_cam / np.maximum(length, 1e-12), [0.0, 0.0, 1.0])
    depth = np.where(hit, channel("dep.T") / np.maximum(coverage, 1e-12), 0.0)
    return NormalImage(n_cam.astype(np.float32), np.clip(coverage, 0, 1).astype(np.float32),
                       depth.astype(np.float32), 2.0 * half / int(resolution))
