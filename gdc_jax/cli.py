"""The `gdc` command: restore | mesh | displace | shade.

    gdc restore IN -o OUT [--checkpoint DIR] [--mesh M.stl --z-scale S --base T] [--preview P.png]
    gdc mesh HEIGHT -o M.stl [--z-scale S --base T --pixel-size P] [--surface-only]
    gdc displace BASE.obj HEIGHT -o OUT.obj [--amount A] [--subdivide N]
    gdc shade HEIGHT -o P.png [--z-scale S --azimuth A --elevation E]

Heights are in gray levels (0..255). Outputs go by extension: .png (16-bit,
gray·257), .exr (float32), .tif/.tiff (float32), .npy; meshes .stl, .ply,
.obj, .off. An animated GIF restores to a folder of frames.

Input policy of `restore` (see :func:`interpret_image`): 8-bit gray is
restored; RGB with three equal channels is read as gray (warning), other RGB
is refused; an alpha channel is the validity mask; 16-bit or float data
with more than 256 levels is already above 8-bit precision and is written
through unchanged unless --force (then it is rounded to 8 bits and
restored).

Errors print one line ``gdc: error: <file>: <reason>`` and exit with status
1 (2 for bad usage, from argparse); no partial output is left behind.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from gdc_jax import checkpoint
from gdc_jax import io
from gdc_jax import quantize
from gdc_jax import relief
from gdc_jax import shading

PROG = "gdc"
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "default"
DEFAULT_MAX_PIXELS = 50_000_000
INPUT_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".gif")
FRAME_FORMATS = ("png", "exr", "tif", "npy")
TRAIN_HINT = ("train one with `python -m experiments.train --config experiments/configs/tiny.py "
              "--workdir runs/tiny` and pass --checkpoint runs/tiny")
LEVELS_PER_16BIT = 257  # 8-bit data stored in 16 bits: v = g·257 (as io's 16-bit PNG)


class CliError(Exception):
  """A user-facing failure; str() is '<file>: <reason>'."""


def _warn(message: str) -> None:
  print(f"{PROG}: warning: {message}", file=sys.stderr)


# ----------------------------------------------------------------------------
# Input interpretation


class GrayInput(NamedTuple):
  """An input image as the restorer needs it.

  levels: [H, W] uint8 gray levels to restore, or float32 heights (gray
    levels) to write through when `passthrough`.
  mask: [H, W] bool validity from an alpha channel, or None (all valid).
  """

  levels: np.ndarray
  mask: np.ndarray | None
  passthrough: bool


def interpret_image(name: str, image: np.ndarray, *, force: bool = False,
                    warn=_warn) -> GrayInput:
  """Turns a decoded image [H, W] or [H, W, C] into gray levels, mask and a mode.

  * 1 channel: gray. 2 (LA) or 4 (RGBA) channels: the last is alpha, and
    alpha > 0 is the validity mask.
  * RGB(A) with three equal channels: gray (warning); differing channels:
    refused (a color picture is not a height map).
  * uint8: restored. uint16 that are all multiples of 257 (8-bit data in a
    16-bit file): divided by 257 and restored. Other uint16, or float with
    non-integer values: above 8-bit precision, written through as gray
    levels (v/257 for uint16) unless force, which rounds to 8 bits first.
  """
  image = np.asarray(image)
  if image.ndim == 3 and image.shape[-1] == 1:
    image = image[..., 0]
  alpha = None
  if image.ndim == 3 and image.shape[-1] in (2, 4):
    alpha, image = image[..., -1], image[..., :-1]
  mask = None
  if alpha is not None:
    mask = np.asarray(alpha) > 0
    if not mask.any():
      raise CliError(f"{name}: alpha channel is zero everywhere, no valid pixel to restore")
    if mask.all():
      mask = None
  if image.ndim == 3:
    channels = image.shape[-1] + (alpha is not None)
    if image.shape[-1] == 3:
      spread = int(np.max(np.ptp(image.astype(np.float64), axis=-1), initial=0))
      if spread:
        raise CliError(
            f"{name}: color image (RGB channels differ by up to {spread} levels); a height map "
            "must be grayscale: convert it if its luminance really encodes height")
      warn(f"{name}: RGB image with three equal channels, read as grayscale")
      image = image[..., 0]
    elif image.shape[-1] != 1 or image.ndim != 3:
      raise CliError(f"{name}: unsupported image with {channels} channels")
    else:
      image = image[..., 0]
  if image.ndim != 2:
    raise CliError(f"{name}: unsupported image of shape {image.shape}")

  if image.dtype == np.uint8:
    return GrayInput(image, mask, False)
  if image.dtype == np.bool_:
    return GrayInput(image.astype(np.uint8) * 255, mask, False)
  if image.dtype == np.uint16 or (np.issubdtype(image.dtype, np.integer)
                                  and image.min() >= 0 and image.max() <= 65535):
    values = image.astype(np.int64)
    if np.all(values % LEVELS_PER_16BIT == 0):
      warn(f"{name}: 16-bit image holds 8-bit data (all values multiples of 257), restoring it")
      return GrayInput((values // LEVELS_PER_16BIT).astype(np.uint8), mask, False)
    heights = values.astype(np.float32) / LEVELS_PER_16BIT
    kind = "16-bit"
  elif np.issubdtype(image.dtype, np.floating):
    heights = image.astype(np.float32)
    if not np.all(np.isfinite(heights)):
      raise CliError(f"{name}: image contains NaN or Inf values")
    if np.all(heights == np.round(heights)) and heights.min() >= 0 and heights.max() <= 255:
      return GrayInput(heights.astype(np.uint8), mask, False)
    kind = "floating-point"
  else:
    raise CliError(f"{name}: unsupported sample type {image.dtype}")
  if not force:
    warn(f"{name}: {kind} image is already above 8-bit precision; writing it through "
         "unchanged (use --force to round it to 8 bits and restore)")
    return GrayInput(heights, mask, True)
  warn(f"{name}: --force: rounding the {kind} image to 8 bits before restoring")
  return GrayInput(quantize.to_uint(heights), mask, False)


def read_input_frames(path: Path, max_pixels: int) -> list[np.ndarray]:
  """Decoded frames of IN (one for still images), refusing oversize ones before decoding."""
  ext = path.suffix.lower()
  if ext not in INPUT_EXTENSIONS:
    raise CliError(f"{path}: unsupported input format {ext or '(none)'!r}; "
                   f"use one of {', '.join(INPUT_EXTENSIONS)}")
  try:
    height, width, frames = io.image_size(path)
  except io.FormatError as e:
    from PIL import Image  # pylint: disable=g-import-not-at-top

    if isinstance(e.__cause__, Image.DecompressionBombError):  # over 2 x Image.MAX_IMAGE_PIXELS
      raise CliError(f"{path}: image exceeds --max-pixels {max_pixels} by more than twice "
                     "(a decompression bomb?); raise the limit if the file is trusted") from e
    raise
  if height == 0 or width == 0:
    raise CliError(f"{path}: zero-size image ({width}x{height})")
  if height * width > max_pixels:
    raise CliError(f"{path}: image of {width}x{height} = {height * width} pixels exceeds "
                   f"--max-pixels {max_pixels} (raise it if the file is trusted)")
  if ext == ".gif":
    if frames * height * width > 10 * max_pixels:
      raise CliError(f"{path}: {frames} frames of {width}x{height} exceed 10 x --max-pixels")
    return io.read_gif_frames(path, max_pixels=max_pixels)
  return [io.read_raster(path, max_pixels=max_pixels)]


def read_finite_height(path: str | os.PathLike) -> np.ndarray:
  """A height map [H, W] float32 with only finite values (for meshes)."""
  height = io.read_height(path)
  bad = int(np.size(height) - np.count_nonzero(np.isfinite(height)))
  if bad:
    raise CliError(f"{path}: height map has {bad} NaN or Inf values; fill them before meshing")
  if min(height.shape) < 2:
    raise CliError(f"{path}: height map of {height.shape[1]}x{height.shape[0]} pixels is too "
                   "small for a mesh (at least 2x2)")
  return height


def load_checkpoint(path: str | None):
  """(params, ModelConfig) from --checkpoint, or from the weights shipped in the package."""
  if path is None:
    if not (DEFAULT_WEIGHTS / checkpoint.MODEL_JSON).is_file():
      raise CliError(f"{DEFAULT_WEIGHTS}: no default weights are installed with gdc_jax yet; "
                     f"{TRAIN_HINT}")
    path = DEFAULT_WEIGHTS
  params, config, _ = checkpoint.load_model(path)
  return params, config


# ----------------------------------------------------------------------------
# Outputs


class _Outputs:
  """Collects finished output paths; removes them all if the command fails later."""

  def __init__(self):
    self.paths: list[Path] = []

  def add(self, path) -> None:
    self.paths.append(Path(path))

  def discard(self) -> None:
    for path in reversed(self.paths):
      if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
      else:
        with contextlib.suppress(FileNotFoundError):
          path.unlink()


@contextlib.contextmanager
def _all_or_nothing():
  outputs = _Outputs()
  try:
    yield outputs
  except BaseException:
    outputs.discard()
    raise


def _check_frames_folder(path: Path) -> None:
  if path.exists() and not path.is_dir():
    raise CliError(f"{path}: an animated GIF restores to a folder of frames, but this is a file")
  parent = path.parent if str(path.parent) else Path(".")
  if not parent.is_dir():
    raise CliError(f"{path}: output folder {parent} does not exist")


def write_frames(folder: Path, stem: str, heights: np.ndarray, fmt: str) -> list[Path]:
  """Writes heights [N, H, W] as folder/<stem>_0000.<fmt>, ...; all files or none."""
  staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent or "."))
  names = [f"{stem}_{k:04d}.{fmt}" for k in range(len(heights))]
  try:
    for name, frame in zip(names, heights):
      io.write_height(staging / name, frame)
    if not folder.exists():
      os.replace(staging, folder)
      return [folder / name for name in names]
    for name in names:
      os.replace(staging / name, folder / name)
    return [folder / name for name in names]
  finally:
    shutil.rmtree(staging, ignore_errors=True)


def write_relief(path, height, args) -> None:
  try:
    vertices, faces = relief.relief_solid(height, z_scale=args.z_scale, base=args.base,
                                          pixel_size=args.pixel_size,
                                          surface_only=args.surface_only)
  except ValueError as e:
    raise CliError(f"{path}: {e}") from e
  io.write_mesh(path, vertices, faces)


def _shade_kwargs(args) -> dict:
  return dict(z_scale=args.shade_z_scale, azimuth_deg=args.azimuth, elevation_deg=args.elevation)


# ----------------------------------------------------------------------------
# Subcommands


def cmd_restore(args) -> int:
  """gdc restore IN -o OUT: restores an 8-bit image (or GIF frames) to float heights."""
  from gdc_jax import inference  # pylint: disable=g-import-not-at-top  (jax is slow to import)

  source = Path(args.input)
  out = Path(args.output)
  frames = read_input_frames(source, args.max_pixels)
  animated = len(frames) > 1
  if animated or (source.suffix.lower() == ".gif" and out.suffix.lower() not in io.HEIGHT_EXTENSIONS):
    _check_frames_folder(out)
    if args.mesh or args.preview:
      raise CliError(f"{source}: --mesh and --preview take a single image, not {len(frames)} "
                     "frames; restore the frames, then run `gdc mesh` / `gdc shade` on one")
  else:
    io.check_output_path(out, io.HEIGHT_EXTENSIONS)
  if args.mesh:
    io.check_output_path(args.mesh, io.MESH_EXTENSIONS)
  if args.preview:
    io.check_output_path(args.preview, (".png",))

  notes = set()
  def warn_once(message):
    if message not in notes:
      notes.add(message)
      _warn(message)
  if source.suffix.lower() in (".jpg", ".jpeg"):
    _warn(f"{source}: JPEG is lossy; its compression artefacts are not what the model was "
          "trained to remove (quantization only)")
  gray_inputs = [interpret_image(str(source), f, force=args.force,
                                 warn=(lambda m: None) if animated else warn_once) for f in frames]
  shapes = {g.levels.shape for g in gray_inputs}
  if len(shapes) != 1:
    raise CliError(f"{source}: frames differ in size: {sorted(shapes)}")
  (shape,) = shapes
  if min(shape) < inference.MIN_SIDE:
    raise CliError(f"{source}: image of {shape[1]}x{shape[0]} pixels is smaller than the "
                   f"minimum {inference.MIN_SIDE}x{inference.MIN_SIDE}")

  if all(g.passthrough for g in gray_inputs):
    restored = np.stack([g.levels for g in gray_inputs]).astype(np.float32)
  else:
    params, config = load_checkpoint(args.checkpoint)
    gray = np.stack([g.levels for g in gray_inputs])
    masks = [g.mask for g in gray_inputs]
    mask = None if all(m is None for m in masks) else np.stack(
        [np.ones(shape, bool) if m is None else m for m in masks])
    try:
      restored = inference.restore(gray, params, config, tile=args.tile,
                                   batch_size=args.batch_size, progress=not args.quiet, mask=mask)
    except ValueError as e:
      raise CliError(f"{source}: {e}") from e

  with _all_or_nothing() as outputs:
    if animated or out.suffix.lower() not in io.HEIGHT_EXTENSIONS:
      for path in write_frames(out, source.stem, restored, args.frame_format):
        outputs.add(path)
    else:
      io.write_height(out, restored[0])
      outputs.add(out)
      if args.mesh:
        write_relief(args.mesh, restored[0], args)
        outputs.add(args.mesh)
      if args.preview:
        before = np.asarray(gray_inputs[0].levels, np.float32)
        image = shading.before_after(before, restored[0], mask=gray_inputs[0].mask,
                                     **_shade_kwargs(args))
        io.write_png(args.preview, image)
        outputs.add(args.preview)
  return 0


def cmd_mesh(args) -> int:
  """gdc mesh HEIGHT -o M.stl: a closed printable relief solid, or the surface alone."""
  io.check_output_path(args.output, io.MESH_EXTENSIONS)
  height = read_finite_height(args.height)
  write_relief(args.output, height, args)
  return 0


def cmd_displace(args) -> int:
  """gdc displace BASE HEIGHT -o OUT.obj: displaces a base mesh along its normals through its UVs."""
  out = io.check_output_path(args.output, io.MESH_EXTENSIONS)
  height = read_finite_height(args.height)
  mesh = io.read_mesh(args.base)
  uv = getattr(mesh.visual, "uv", None)
  if uv is None or len(uv) != len(mesh.vertices):
    raise CliError(f"{args.base}: mesh has no UV (texture) coordinates to map the height through")
  amount = args.amount
  if amount is None:
    amount = 0.02 * float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
  if args.subdivide < 0:
    raise CliError(f"{args.base}: --subdivide must be >= 0, got {args.subdivide}")
  vertices, faces, uv = relief.displace(mesh.vertices, mesh.faces, uv, height, amount=amount,
                                        subdivisions=args.subdivide)
  if out.suffix.lower() == ".obj":
    io.write_obj_with_uv(out, vertices, faces, uv)
  else:
    io.write_mesh(out, vertices, faces)
  return 0


def cmd_shade(args) -> int:
  """gdc shade HEIGHT -o P.png: the lit rendering of a height map."""
  io.check_output_path(args.output, (".png",))
  height = io.read_height(args.height)
  if min(height.shape) < 2:
    raise CliError(f"{args.height}: height map too small to shade (at least 2x2)")
  finite = np.isfinite(height)
  mask = None if finite.all() else finite
  intensity = shading.shade(np.where(finite, height, 0.0), mask=mask, **_shade_kwargs(args))
  io.write_png(args.output, shading.to_uint8(intensity))
  return 0


# ----------------------------------------------------------------------------
# Parser


def _add_mesh_options(parser) -> None:
  group = parser.add_argument_group("relief mesh")
  group.add_argument("--z-scale", type=float, default=1.0,
                     help="mesh units per gray level (default 1)")
  group.add_argument("--base", type=float, default=10.0,
                     help="base thickness under level 0, mesh units (default 10)")
  group.add_argument("--pixel-size", type=float, default=1.0,
                     help="mesh units between pixels (default 1)")
  group.add_argument("--surface-only", action="store_true",
                     help="only the top surface, not a closed solid")


def _add_shade_options(parser) -> None:
  group = parser.add_argument_group("shading")
  group.add_argument("--shade-z-scale", type=float, default=1.0,
                     help="height exaggeration of the rendering (default 1)")
  group.add_argument("--azimuth", type=float, default=shading.DEFAULT_AZIMUTH_DEG,
                     help="light azimuth, degrees counter-clockwise from +x (default 135: upper left)")
  group.add_argument("--elevation", type=float, default=shading.DEFAULT_ELEVATION_DEG,
                     help="light elevation above the horizon, degrees (default 25: grazing)")


def _pixel_count(text: str) -> int:
  """--max-pixels value: an integer, also in float notation (50e6)."""
  try:
    value = float(text)
  except ValueError as e:
    raise argparse.ArgumentTypeError(f"not a number: {text!r}") from e
  if not value > 0 or value != int(value):
    raise argparse.ArgumentTypeError(f"must be a positive whole number, got {text!r}")
  return int(value)


def build_parser() -> argparse.ArgumentParser:
  from gdc_jax import inference  # pylint: disable=g-import-not-at-top

  parser = argparse.ArgumentParser(
      prog=PROG, description="Geometric decontouring of 8-bit height maps (GDCNet).")
  sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

  p = sub.add_parser("restore", help="restore float heights from an 8-bit grayscale image",
                     description=cmd_restore.__doc__)
  p.add_argument("input", metavar="IN", help="8-bit grayscale PNG/TIFF/BMP/JPEG or animated GIF")
  p.add_argument("-o", "--output", metavar="OUT", required=True,
                 help="height file (.png 16-bit, .exr, .tif, .npy) or, for a GIF, a folder")
  p.add_argument("--checkpoint", metavar="DIR", help="model directory or training workdir "
                 "(default: the weights shipped in gdc_jax/weights/default)")
  p.add_argument("--mesh", metavar="M", help="also write a relief mesh (.stl, .ply, .obj, .off)")
  p.add_argument("--preview", metavar="P.png", help="also write a lit before/after rendering")
  p.add_argument("--frame-format", choices=FRAME_FORMATS, default="png",
                 help="file format of GIF frames (default png, 16-bit)")
  p.add_argument("--force", action="store_true",
                 help="restore inputs above 8-bit precision (rounded to 8 bits first)")
  p.add_argument("--max-pixels", type=_pixel_count, default=DEFAULT_MAX_PIXELS,
                 help=f"refuse larger images (decompression bombs; default {DEFAULT_MAX_PIXELS})")
  p.add_argument("--tile", type=int, default=inference.DEFAULT_TILE,
                 help=f"network window side in pixels (default {inference.DEFAULT_TILE})")
  p.add_argument("--batch-size", type=int, default=inference.DEFAULT_BATCH_SIZE,
                 help=f"windows per network call (default {inference.DEFAULT_BATCH_SIZE})")
  p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
  _add_mesh_options(p)
  _add_shade_options(p)
  p.set_defaults(func=cmd_restore)

  p = sub.add_parser("mesh", help="relief solid (or surface) of a height map",
                     description=cmd_mesh.__doc__)
  p.add_argument("height", metavar="HEIGHT", help="height map (.exr, .tif, .npy, .png)")
  p.add_argument("-o", "--output", metavar="M", required=True, help="mesh (.stl, .ply, .obj, .off)")
  _add_mesh_options(p)
  p.set_defaults(func=cmd_mesh)

  p = sub.add_parser("displace", help="displace a base mesh by a height map through its UVs",
                     description=cmd_displace.__doc__)
  p.add_argument("base", metavar="BASE", help="base mesh with UVs (.obj)")
  p.add_argument("height", metavar="HEIGHT", help="height map (.exr, .tif, .npy, .png)")
  p.add_argument("-o", "--output", metavar="OUT", required=True,
                 help="displaced mesh (.obj keeps UVs; .stl, .ply, .off)")
  p.add_argument("--amount", type=float, default=None,
                 help="displacement of the white level 255, mesh units "
                      "(default 2%% of the base mesh's bounding-box diagonal)")
  p.add_argument("--subdivide", type=int, default=0,
                 help="midpoint subdivision steps before displacing, x4 faces each (default 0)")
  p.set_defaults(func=cmd_displace)

  p = sub.add_parser("shade", help="lit rendering of a height map", description=cmd_shade.__doc__)
  p.add_argument("height", metavar="HEIGHT", help="height map (.exr, .tif, .npy, .png)")
  p.add_argument("-o", "--output", metavar="P.png", required=True, help="rendering (.png)")
  _add_shade_options(p)
  p.set_defaults(func=cmd_shade)
  return parser


def main(argv: Sequence[str] | None = None) -> int:
  """Runs `gdc` with argv (default sys.argv[1:]); returns the exit status."""
  from PIL import Image  # pylint: disable=g-import-not-at-top

  args = build_parser().parse_args(argv)
  pil_limit = Image.MAX_IMAGE_PIXELS
  if getattr(args, "max_pixels", None) is not None:
    Image.MAX_IMAGE_PIXELS = args.max_pixels  # Pillow warns above it and refuses above twice it
  try:
    return args.func(args)
  except (CliError, io.FormatError, checkpoint.CheckpointError) as e:
    print(f"{PROG}: error: {e}", file=sys.stderr)
    return 1
  finally:
    Image.MAX_IMAGE_PIXELS = pil_limit  # a process-wide setting; main may run in-process


if __name__ == "__main__":
  sys.exit(main())
