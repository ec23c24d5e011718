"""The height-map subcommands of `gdc`: mesh, displace and shade (and the relief of `gdc restore --mesh`).

Each reads a height map (the pixel limit checked from the header, units as
recorded or given), checks every flag against float32 before any geometry is
made (gdc_jax.surfaces.relief and shading name the parameter; here it is
named as the flag), writes its one output atomically and, unless -q, says
what it wrote on one line (``gdc: wrote relief.stl (closed solid, 51.1 × 51.1
× 133 mesh units (x × y × z), 73,070 triangles, 0.8 s)``).

gdc_jax.apps.cli defines the flags and imports this module only when a
command runs (numpy, the files layer; jax in the functions that need it).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from gdc_jax.apps import flags
from gdc_jax.files import formats
from gdc_jax.files import input_policy
from gdc_jax.files import outputs

MAX_SUBDIVIDE = 8  # x4 faces per step: 65536 x the base mesh at most


MAX_DISPLACED_FACES = 20_000_000  # about 1.5 GB of vertices, faces and UVs


def read_height_input(path: str | os.PathLike, units: str | None = None,
                      max_pixels: int = input_policy.DEFAULT_MAX_PIXELS) -> np.ndarray:
  """A height map [H, W] float32 in gray levels (formats.read_height), warning on doubtful units.

  units: what a file that records none holds (--units); None: gray levels.
  max_pixels: refuse a larger file (--max-pixels), by its header (formats.height_shape)
    before anything is decoded.
  """
  shape = formats.height_shape(path)
  count = int(np.prod(shape, dtype=object))  # Python ints: a header may claim anything
  if count > max_pixels:
    size = (f"{shape[1]}x{shape[0]} = {count} pixels" if len(shape) == 2
            else f"shape {shape} = {count} values")
    raise flags.CliError(f"{path}: height map of {size} exceeds --max-pixels {max_pixels} "
                   "(raise it if the file is trusted)")
  height = formats.read_height(path, units=units)
  if units is None and Path(path).suffix.lower() != ".png" and formats.height_record(path) is None:
    top = float(np.nanmax(height)) if np.isfinite(height).any() else 0.0
    if 0.0 < top <= 1.0:
      flags.warn(f"{path}: records no units and its values lie in 0..1; reading them as gray levels "
            "(pass --units fraction if they are fractions of full scale, as `gdc restore` "
            "writes .npy by default)")
  return height


def read_finite_height(path: str | os.PathLike, units: str | None = None,
                       max_pixels: int = input_policy.DEFAULT_MAX_PIXELS) -> np.ndarray:
  """A height map [H, W] float32 in gray levels with only finite values (for meshes)."""
  height = read_height_input(path, units, max_pixels)
  bad = int(np.size(height) - np.count_nonzero(np.isfinite(height)))
  if bad:
    raise flags.CliError(f"{path}: height map has {bad} NaN or Inf values; fill them before meshing")
  if min(height.shape) < 2:
    raise flags.CliError(f"{path}: height map of {height.shape[1]}x{height.shape[0]} pixels is too "
                   "small for a mesh (at least 2x2)")
  return height


# The flags of the parameters that gdc_jax.surfaces names in its errors (ReliefError.parameter).
RELIEF_FLAGS = {"base": "--base", "pixel_size": "--pixel-size", "z_scale": "--z-scale",
                "amount": "--amount"}


SHADE_FLAGS = {"z_scale": "--shade-z-scale"}


def flag_error(source, error, flag_of: dict[str, str]) -> flags.CliError:
  """A relief.ReliefError (or shading.ShadeError) as '<source>: <flag> <value> <reason>'."""
  flag = flag_of.get(error.parameter)
  return flags.CliError(f"{source}: {error.named(flag) if flag else error.reason}")


def check_relief_base(source, lowest: float, args, highest: float | None = None,
                       shape: tuple[int, int] = (2, 2)) -> None:
  """Before any work: the solid's floor stays below its lowest point (base + z_scale·lowest
  > 0), and heights in [lowest, highest] on a `shape` grid fit float32 (relief.check_solid)."""
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  if not args.surface_only and args.base + args.z_scale * lowest <= 0:
    raise flags.CliError(f"{source}: --base {args.base:g} leaves no solid under the lowest point "
                   f"(z = {args.base + args.z_scale * lowest:g}); raise --base")
  try:
    relief.check_solid(shape, lowest, lowest if highest is None else highest,
                       z_scale=args.z_scale, base=args.base, pixel_size=args.pixel_size,
                       surface_only=args.surface_only)
  except relief.ReliefError as e:
    raise flag_error(source, e, RELIEF_FLAGS) from e


def write_relief(path, height, args, *, name=None) -> tuple[np.ndarray, np.ndarray]:
  """The relief mesh of `height` (per --z-scale, --base, --pixel-size, --max-error,
  --surface-only) to `path`; returns its vertices [V, 3] and faces [F, 3]."""
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  try:
    vertices, faces = relief.relief_solid(height, z_scale=args.z_scale, base=args.base,
                                          pixel_size=args.pixel_size,
                                          surface_only=args.surface_only,
                                          max_error=relief.max_error(args.max_error, args.z_scale))
  except relief.ReliefError as e:
    raise flag_error(name or path, e, RELIEF_FLAGS) from e
  except ValueError as e:
    raise flags.CliError(f"{name or path}: {e}") from e
  formats.write_mesh(path, vertices, faces)
  return vertices, faces


def mesh_text(vertices: np.ndarray, faces: np.ndarray, args) -> str:
  """What a relief mesh is, for its report line: kind, size x × y × z in mesh units, triangles.

  x and y are (pixels − 1) × --pixel-size; z runs from 0 to --base + --z-scale
  × the highest gray level (the surface alone: --z-scale × the heights).
  """
  x, y, z = np.ptp(vertices, axis=0)
  kind = "surface" if args.surface_only else "closed solid"
  return f"{kind}, {x:.4g} × {y:.4g} × {z:.4g} mesh units (x × y × z), {len(faces):,} triangles"


def shade_kwargs(args) -> dict:
  """shading.shade's keywords from the flags --shade-z-scale, --azimuth and --elevation (°)."""
  return dict(z_scale=args.shade_z_scale, azimuth_deg=args.azimuth, elevation_deg=args.elevation)


def _report(args, path, details: str, start: float) -> None:
  if not args.quiet:
    flags.say(flags.wrote(path, f"{details}, {flags.seconds_text(time.perf_counter() - start)}"))


def cmd_mesh(args) -> int:
  """gdc mesh HEIGHT -o M.stl: a closed printable relief solid, or the surface alone."""
  start = time.perf_counter()
  out = outputs.check_file_output(Path(args.output), formats.MESH_EXTENSIONS)
  outputs.check_outputs([("HEIGHT", Path(args.height))], [("-o", out)])
  height = read_finite_height(args.height, args.units, args.max_pixels)
  check_relief_base(args.height, float(height.min()), args, float(height.max()), height.shape)
  vertices, faces = write_relief(out, height, args)
  _report(args, out, mesh_text(vertices, faces, args), start)
  return 0


def cmd_displace(args) -> int:
  """gdc displace BASE HEIGHT -o OUT.obj: displaces a base mesh along its normals through its UVs."""
  start = time.perf_counter()
  out = outputs.check_file_output(Path(args.output), formats.MESH_EXTENSIONS)
  outputs.check_outputs([("BASE", Path(args.base)), ("HEIGHT", Path(args.height))], [("-o", out)])
  height = read_finite_height(args.height, args.units, args.max_pixels)
  mesh = formats.read_mesh(args.base)
  uv = getattr(mesh.visual, "uv", None)
  if uv is None or len(uv) != len(mesh.vertices):
    raise flags.CliError(f"{args.base}: mesh has no UV (texture) coordinates to map the height through")
  faces_after = len(mesh.faces) * 4 ** args.subdivide
  if faces_after > MAX_DISPLACED_FACES:
    raise flags.CliError(f"{args.base}: --subdivide {args.subdivide} would make {faces_after} faces "
                   f"from {len(mesh.faces)} (at most {MAX_DISPLACED_FACES}); use fewer steps")
  amount = args.amount
  if amount is None:
    with np.errstate(over="ignore"):  # a base mesh beyond float32 is refused by relief.displace
      amount = 0.02 * float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  try:
    vertices, faces, uv = relief.displace(mesh.vertices, mesh.faces, uv, height, amount=amount,
                                          subdivisions=args.subdivide)
  except relief.ReliefError as e:
    raise flag_error(args.base, e, RELIEF_FLAGS) from e
  if out.suffix.lower() == ".obj":
    formats.write_obj_with_uv(out, vertices, faces, uv)
  else:
    formats.write_mesh(out, vertices, faces)
  _report(args, out, f"{len(vertices):,} vertices, {len(faces):,} triangles, displaced up to "
          f"{amount:.4g} mesh units", start)
  return 0


def cmd_shade(args) -> int:
  """gdc shade HEIGHT -o P.png: the lit rendering of a height map."""
  from gdc_jax.surfaces import shading  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  start = time.perf_counter()
  out = outputs.check_file_output(Path(args.output), (".png",))
  outputs.check_outputs([("HEIGHT", Path(args.height))], [("-o", out)])
  height = read_height_input(args.height, args.units, args.max_pixels)
  if min(height.shape) < 2:
    raise flags.CliError(f"{args.height}: height map too small to shade (at least 2x2)")
  finite = np.isfinite(height)
  if not finite.any():
    raise flags.CliError(f"{args.height}: height map holds only NaN or Inf values; nothing to shade")
  mask = None if finite.all() else finite
  try:
    intensity = shading.shade(np.where(finite, height, 0.0), mask=mask, **shade_kwargs(args))
  except shading.ShadeError as e:
    raise flag_error(args.height, e, SHADE_FLAGS) from e
  formats.write_png(out, shading.to_uint8(intensity))
  _report(args, out, f"lit rendering, {flags.size_text(height.shape)}", start)
  return 0
