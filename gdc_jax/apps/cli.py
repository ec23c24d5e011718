"""The `gdc` command: restore | mesh | displace | shade | app.

    gdc restore IN -o OUT [--checkpoint DIR] [--mesh M.stl --z-scale S --base T] [--preview P.png]
    gdc restore IN... -o OUTDIR/ [--format png|exr|tif|npy] [--mesh stl] [--preview png]
    gdc mesh HEIGHT -o M.stl [--z-scale S --base T --pixel-size P --max-error E] [--surface-only]
    gdc displace BASE.obj HEIGHT -o OUT.obj [--amount A] [--subdivide N]
    gdc shade HEIGHT -o P.png [--z-scale S --azimuth A --elevation E]
    gdc app [--host 127.0.0.1 --port 7860]   (needs the extra: pip install 'gdc_jax[app]')

Heights are gray levels (0..255) inside. Outputs go by extension: .png
(16-bit, gray·257, i.e. 0..65535 = 0..1 of full scale), .exr, .tif/.tiff,
.npy (float32, by default in 0..1 of the input's full scale like height-map
tools read PNGs; --units levels keeps gray levels; EXR and TIFF record the
choice, so `gdc mesh` and `gdc shade` read them back as gray levels); meshes
.stl, .ply, .obj, .off. A multi-frame input (animated GIF or APNG,
multi-page TIFF) restores to a folder of frames.

Many inputs. `gdc restore` takes files, folders (their files with an image
extension, input_policy.INPUT_EXTENSIONS, not recursive) and globs (expanded here too,
for shells that do not) into a folder, -o OUTDIR/ (an existing folder, or a
name with a trailing slash, created): each input IN gives OUTDIR/<stem>.<format>
(OUTDIR/<stem>/ of frames for an animation), with --mesh FORMAT
OUTDIR/<stem>.<FORMAT> and with --preview png OUTDIR/<stem>_preview.png.
The model loads and compiles once; an input that fails is reported on one
line and the others go on; the run ends with a summary line and exit status 1
if any failed. Output names that collide, or that name an input, are refused
before any work. A single input file keeps `-o FILE`.

Relief meshes are simplified to within --max-error (mesh z units, gray
levels × --z-scale; default 0.1 gray level × --z-scale; 0 keeps the full
grid), see gdc_jax.surfaces.relief; solids stay closed.

Input policy of `restore` (see :func:`gdc_jax.files.input_policy.read_gray_input`): 8-bit
gray is restored; RGB with three equal channels is read as gray (warning),
other RGB is refused; an alpha channel is the validity mask. 16-bit data is
read at its effective bit depth b, detected from the levels it uses
(input_policy.detect_depth) or given by --bits N: b <= 10 is restored in b-bit levels
(--model auto: the bit-depth model at any depth but 8, then for 2..5 bits
the cell refinement of its refine.json, --refine) and written back in the
file's full scale (16-bit PNG at full precision); b of 11..15 is written
through at full precision with a warning under --model auto (deeper than the
shipped models are trained for, registry.MAX_MODEL_BITS; the one rule of
gdc_jax.restoration.pipeline), restored when --model or --checkpoint names a
model; data using all 16 bits, or float data with more than 256 levels, is written through unchanged unless --force (then it is rounded to 8
bits and restored). JPEG files are restored by the JPEG model (--model
auto; --model default|jpeg|bitdepth overrides), then projected onto the DCT
coefficient cells of the file's quantization table; a 12-bit or CMYK JPEG, or --bits
other than 8 for a JPEG, is refused. --bits outside 1..16 is bad usage (exit
2); outside the container's depth, or fewer bits than the levels the image
uses (--bits never re-quantizes), it is an error before anything is written.
--checkpoint is always a path (./default is a folder); --model NAME picks
shipped weights.

What a run promises about files:
  * every check (flags, inputs, output names and folders) runs before any work;
  * the outputs of an input are written to hidden temporaries beside them and
    renamed into place together, only when all of them succeeded; on any
    failure or interruption the temporaries go and every file that existed
    before is exactly as it was (leftovers of a killed run are removed by the
    next run of the same output); inputs of a batch finished before a
    failure or Ctrl-C keep their outputs;
  * no output may be an input or another output (compared as real files).

What a run says (stderr): one line per output written, ``gdc: wrote
relief.exr (512×512, 8-bit → float32 EXR, model default, 1.9 s)`` (-q:
none), then the summary of a batch; warnings and errors, each on a line of
its own; progress bars only when stderr is a terminal.

Exit status: 0 done; 1 an error, printed as one line ``gdc: error: <file>:
<reason>`` (in a batch: any input failed); 2 bad usage (argparse, naming the
flag); 130 Ctrl-C, 143 SIGTERM. ``--debug`` or GDC_DEBUG=1 also prints the
traceback.

This module is the parser and the entry point only: it imports neither
numpy nor jax, so `gdc --help` and `gdc <command> --help` answer at once.
Each command's module (gdc_jax.apps.restore_command, height_commands, and
those of the commands that gdc_jax.apps.main adds) is imported when that
command runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

from gdc_jax import errors
from gdc_jax.apps import flags
from gdc_jax.restoration import registry

OUTPUT_FORMATS = ("png", "exr", "tif", "npy")  # of folder outputs: a batch, frames
# What the parser reads from modules that import numpy or jax (flags.library_constant).
HEIGHT_UNITS = flags.library_constant("files.formats", "HEIGHT_UNITS")
MAX_SUBDIVIDE = flags.library_constant("apps.height_commands", "MAX_SUBDIVIDE")
MAX_PIXELS = flags.LibraryDefault("files.input_policy", "DEFAULT_MAX_PIXELS")
_MAX_ERROR_LEVELS = flags.library_constant("surfaces.relief", "DEFAULT_MAX_ERROR_LEVELS")


# ----------------------------------------------------------------------------
# The commands: each imports its module when it runs (numpy, the files layer, jax)


def cmd_restore(args) -> int:
  """gdc restore IN... -o OUT: restores 8-bit images (or each frame of an animation) to float heights."""
  from gdc_jax.apps import restore_command  # pylint: disable=g-import-not-at-top  (start-up time)
  return restore_command.run(args)


def cmd_mesh(args) -> int:
  """gdc mesh HEIGHT -o M.stl: a closed printable relief solid, or the surface alone."""
  from gdc_jax.apps import height_commands  # pylint: disable=g-import-not-at-top  (start-up time)
  return height_commands.cmd_mesh(args)


def cmd_displace(args) -> int:
  """gdc displace BASE HEIGHT -o OUT.obj: displaces a base mesh along its normals through its UVs."""
  from gdc_jax.apps import height_commands  # pylint: disable=g-import-not-at-top  (start-up time)
  return height_commands.cmd_displace(args)


def cmd_shade(args) -> int:
  """gdc shade HEIGHT -o P.png: the lit rendering of a height map."""
  from gdc_jax.apps import height_commands  # pylint: disable=g-import-not-at-top  (start-up time)
  return height_commands.cmd_shade(args)


# ----------------------------------------------------------------------------
# The parser


def _refine_choice(text: str) -> str:
  """An argparse type for --refine: 'auto', 'off' or a weight λ >= 0."""
  if text in ("auto", "off"):
    return text
  return str(flags.number(0)(text))


def version() -> str:
  """'gdc 0.1.0 (gdc_jax)': the installed package's version."""
  import importlib.metadata  # pylint: disable=g-import-not-at-top  (start-up time: --version only)

  try:
    return f"{flags.PROG} {importlib.metadata.version('gdc_jax')} (gdc_jax)"
  except importlib.metadata.PackageNotFoundError:  # run from a checkout that is not installed
    return f"{flags.PROG} (gdc_jax, not installed)"


class _VersionAction(argparse.Action):
  """--version: prints version() and exits (argparse's own takes the text before parsing)."""

  def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
               help="print the version and exit"):  # pylint: disable=redefined-builtin
    super().__init__(option_strings, dest, nargs=0, default=default, help=help)

  def __call__(self, parser, namespace, values, option_string=None):
    print(version())
    parser.exit()


def _add_mesh_options(parser) -> None:
  group = parser.add_argument_group("relief mesh")
  group.add_argument("--z-scale", type=flags.positive,
                     default=flags.LibraryDefault("surfaces.relief", "DEFAULT_Z_SCALE"),
                     help="mesh units per gray level, > 0 (default %(default)s): z of a solid "
                          "is --base + --z-scale x gray level")
  group.add_argument("--base", type=flags.number(0),
                     default=flags.LibraryDefault("surfaces.relief", "DEFAULT_BASE"),
                     help="base thickness under level 0, mesh units, >= 0 (default %(default)s)")
  group.add_argument("--pixel-size", type=flags.positive,
                     default=flags.LibraryDefault("surfaces.relief", "DEFAULT_PIXEL_SIZE"),
                     help="mesh units between pixels, > 0 (default %(default)s); x and y only: a "
                          "512x512 map at 0.1 is 51.1 x 51.1 wide whatever its heights, so "
                          "to keep proportions scale --z-scale and --base by the same factor "
                          "(`gdc` reports the mesh's x × y × z)")
  group.add_argument("--max-error", type=flags.number(0), default=None,
                     help="largest vertical deviation of the mesh from the heights at any pixel, "
                          "in mesh z units (gray levels x --z-scale), >= 0; 0 keeps the full "
                          f"grid (default {_MAX_ERROR_LEVELS} gray level x --z-scale)")
  group.add_argument("--surface-only", action="store_true",
                     help="only the top surface, not a closed solid")


def _add_height_units_option(parser) -> None:
  parser.add_argument("--units", choices=HEIGHT_UNITS, default=None,
                      help="what HEIGHT holds if the file records no units (.npy, other tools' "
                           "EXR/TIFF): gray levels (default) or fractions of full scale, as "
                           "`gdc restore` writes by default; recorded units are always used")


def _add_shade_options(parser) -> None:
  group = parser.add_argument_group("shading")
  group.add_argument("--shade-z-scale", type=flags.positive, default=1.0,
                     help="height exaggeration of the rendering, > 0 (default 1)")
  group.add_argument("--azimuth", type=flags.finite,
                     default=flags.LibraryDefault("surfaces.shading", "DEFAULT_AZIMUTH_DEG"),
                     help="light azimuth, degrees counter-clockwise from +x "
                          "(default %(default)s: upper left)")
  group.add_argument("--elevation", type=flags.number(0, 90),
                     default=flags.LibraryDefault("surfaces.shading", "DEFAULT_ELEVATION_DEG"),
                     help="light elevation above the horizon, 0..90 degrees "
                          "(default %(default)s: grazing)")


def _add_quiet_option(parser) -> None:
  parser.add_argument("-q", "--quiet", action="store_true",
                      help="no report of what was written, no progress bar (warnings and errors "
                           "still print)")


class Command(NamedTuple):
  """A subcommand that another front end adds to `gdc` (gdc_jax.apps.main: `gdc app`).

  build_parser calls add_arguments(parser) only when argv names the command
  (`only`), so add_arguments may import the command's module (see
  gdc_jax.apps.main) without slowing `gdc --help` and the other commands.
  add_arguments may set the parser's func itself (parser.set_defaults): run
  None leaves it to do so.
  """

  name: str
  help: str
  description: str
  add_arguments: Callable[[argparse.ArgumentParser], None]
  run: Callable[[argparse.Namespace], int] | None = None


def build_parser(commands: Sequence[Command] = (), only: str | None = None
                 ) -> argparse.ArgumentParser:
  """The parser of `gdc` with its own subcommands and `commands`.

  only: add the arguments of `commands` only to the one of this name (main:
  the command argv names, so that no other command's module is imported);
  None: to every one.
  """
  parser = argparse.ArgumentParser(
      prog=flags.PROG, description="Geometric decontouring of 8-bit height maps (GDCNet).")
  parser.add_argument("--version", action=_VersionAction)
  common = argparse.ArgumentParser(add_help=False)
  common.add_argument("--debug", action="store_true",
                      help="print the traceback of an error (also: environment GDC_DEBUG=1)")
  sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

  p = sub.add_parser("restore", help="restore float heights from an 8-bit grayscale image",
                     description=cmd_restore.__doc__, parents=[common])
  p.add_argument("inputs", metavar="IN", nargs="+",
                 help="8-bit grayscale PNG/TIFF/BMP/JPEG, or animated GIF/APNG, multi-page TIFF; "
                      "several files, folders or globs restore into -o OUTDIR/")
  p.add_argument("-o", "--output", metavar="OUT", required=True,
                 help="height file (.png 16-bit, .exr, .tif, .npy); a folder for several inputs "
                      "(OUTDIR/<stem>.<format>; a trailing slash creates it) or for the frames "
                      "of an animation")
  p.add_argument("--format", "--frame-format", dest="format", choices=OUTPUT_FORMATS,
                 default=None, help="file format of outputs in a folder (default png, 16-bit)")
  p.add_argument("--units", choices=HEIGHT_UNITS, default="fraction",
                 help="float outputs (.exr, .tif, .npy) in fractions 0..1 of the input's full "
                      "scale, as height-map tools read PNGs (default), or in gray levels; "
                      "EXR and TIFF record it, .npy cannot")
  p.add_argument("--checkpoint", metavar="DIR", type=Path,
                 help="model directory or training workdir, always a path (./default is a "
                      "folder; --model picks shipped weights by name)")
  p.add_argument("--mesh", metavar="M", help="also write a relief mesh (.stl, .ply, .obj, .off); "
                 "with several inputs a format (stl, ...) for OUTDIR/<stem>.<format>")
  p.add_argument("--preview", metavar="P.png", help="also write a lit before/after rendering; "
                 "with several inputs `png`, for OUTDIR/<stem>_preview.png")
  p.add_argument("--force", action="store_true",
                 help="restore inputs above 8-bit precision (rounded to 8 bits first)")
  p.add_argument("--bits", type=flags.bits, default=None, metavar="N",
                 help="effective bits of the input's levels, 1..its container depth, never "
                      "fewer than the levels it uses (default: 8 for 8-bit files, detected from "
                      "the levels used for 16-bit ones)")
  p.add_argument("--model", choices=registry.MODEL_CHOICES, default=registry.AUTO,
                 help="shipped weights: 'jpeg' for JPEG inputs, 'default' for 8-bit data and "
                      "'bitdepth' for other depths (auto, the default), or one of them for every "
                      "input; --checkpoint overrides")
  p.add_argument("--max-pixels", type=flags.number(1, integer=True), default=MAX_PIXELS,
                 help="refuse larger images (decompression bombs; default %(default)s)")
  p.add_argument("--tile", type=flags.number(1, integer=True), default=None,
                 help="network window side in pixels (default: 1024; 128 for data deeper "
                      "than 8 bits, gdc_jax.restoration.inference.DEEP_TILE)")
  p.add_argument("--batch-size", type=flags.number(1, integer=True),
                 default=flags.LibraryDefault("restoration.inference", "DEFAULT_BATCH_SIZE"),
                 help="windows per network call, >= 1 (default %(default)s)")
  p.add_argument("--ensemble", action="store_true",
                 help="average over the 8 flips and rotations (self-ensemble: a few tenths of "
                 "a dB better, about 8x slower)")
  p.add_argument("--refine", type=_refine_choice, default="auto", metavar="auto|off|WEIGHT",
                 help="smooth the network's surface inside the quantization cell (thin-plate, "
                      "weight WEIGHT to the network's); auto, the default: the model's refine.json "
                      "weight for the input's bits (2..5-bit data with the shipped models)")
  _add_quiet_option(p)
  _add_mesh_options(p)
  _add_shade_options(p)
  p.set_defaults(func=cmd_restore)

  p = _height_command(sub, common, cmd_mesh, "relief solid (or surface) of a height map",
                      ("M", "mesh (.stl, .ply, .obj, .off)"))
  _add_mesh_options(p)

  p = _height_command(sub, common, cmd_displace,
                      "displace a base mesh by a height map through its UVs",
                      ("OUT", "displaced mesh (.obj keeps UVs; .stl, .ply, .off)"),
                      base=("BASE", "base mesh with UVs (.obj)"))
  p.add_argument("--amount", type=flags.positive, default=None,
                 help="displacement of the white level 255, mesh units, > 0 "
                      "(default 2%% of the base mesh's bounding-box diagonal)")
  p.add_argument("--subdivide", type=flags.number(0, MAX_SUBDIVIDE, integer=True), default=0,
                 help=f"midpoint subdivision steps before displacing, x4 faces each, "
                      f"0..{MAX_SUBDIVIDE} (default 0)")

  p = _height_command(sub, common, cmd_shade, "lit rendering of a height map",
                      ("P.png", "rendering (.png)"))
  _add_shade_options(p)

  for command in commands:
    p = sub.add_parser(command.name, help=command.help, description=command.description,
                       parents=[common])
    p.set_defaults(func=command.run)
    if only is None or only == command.name:
      command.add_arguments(p)
  return parser


def _height_command(sub, common, func, help_text: str, output: tuple[str, str],
                    base: tuple[str, str] | None = None) -> argparse.ArgumentParser:
  """A subcommand NAME [BASE] HEIGHT -o OUT [--units --max-pixels] running func (its docstring)."""
  p = sub.add_parser(func.__name__.removeprefix("cmd_"), help=help_text,
                     description=func.__doc__, parents=[common])
  if base is not None:
    p.add_argument("base", metavar=base[0], help=base[1])
  p.add_argument("height", metavar="HEIGHT", help="height map (.exr, .tif, .npy, .png)")
  p.add_argument("-o", "--output", metavar=output[0], required=True, help=output[1])
  _add_height_units_option(p)
  _add_quiet_option(p)
  p.add_argument("--max-pixels", type=flags.number(1, integer=True), default=MAX_PIXELS,
                 help="refuse larger height maps, by the file's header before decoding "
                      "(decompression bombs; default %(default)s)")
  p.set_defaults(func=func)
  return p


# ----------------------------------------------------------------------------
# Entry point: one error handler (gdc_jax.errors.handle)


class _Reported(errors.UserError):
  """A known error, carried to errors.handle as its final one-line message."""


def _subject(args) -> str:
  """The file an error without a file name is about: the command's first input."""
  for name in ("inputs", "base", "height"):
    value = getattr(args, name, None)
    if value:
      return str(value[0] if isinstance(value, list) else value)
  return flags.PROG


def command_named(argv: Sequence[str]) -> str:
  """The subcommand that argv names: its first word that is not an option ('' if none)."""
  return next((arg for arg in argv if not arg.startswith("-")), "")


def main(argv: Sequence[str] | None = None, commands: Sequence[Command] = ()) -> int:
  """Runs `gdc` with argv (default sys.argv[1:]) and extra `commands`; returns the exit status.

  Ctrl-C exits 130 and SIGTERM 143 (the `with` blocks remove their
  temporaries on the way out); a known error is one line, exit 1.
  """
  argv = sys.argv[1:] if argv is None else list(argv)
  args = build_parser(commands, only=command_named(argv)).parse_args(argv)

  def run() -> int:
    try:
      return args.func(flags.resolve_defaults(args))
    except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
      if not errors.is_user_error(e):
        raise
      raise _Reported(flags.error_message(e, _subject(args))) from e

  return errors.handle(run, flags.PROG, errors.debug_requested(args.debug))


if __name__ == "__main__":
  sys.exit(main())
