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

Exit status: 0 done; 1 an error, printed as one line ``gdc: error: <file>:
<reason>`` (in a batch: any input failed); 2 bad usage (argparse, naming the
flag); 130 Ctrl-C, 143 SIGTERM. ``--debug`` or GDC_DEBUG=1 also prints the
traceback.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from gdc_jax import errors
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.apps import flags
from gdc_jax.files import input_policy
from gdc_jax.files import outputs
from gdc_jax.restoration import model_folder
from gdc_jax.restoration import registry
from gdc_jax.apps import height_commands

# Modules that import jax (checkpoint, inference, relief, shading) load inside
# the commands, so `gdc --help` answers at once.

OUTPUT_FORMATS = ("png", "exr", "tif", "npy")  # of folder outputs: a batch, frames
MESH_FORMATS = tuple(ext[1:] for ext in formats.MESH_EXTENSIONS)


# ----------------------------------------------------------------------------
# Inputs (the input policy itself is input_policy.read_gray_input)


def _refine_choice(text: str) -> str:
  """An argparse type for --refine: 'auto', 'off' or a weight λ >= 0."""
  if text in ("auto", "off"):
    return text
  return str(flags.number(0)(text))


def frame_names(stem: str, count: int, fmt: str) -> list[str]:
  """<stem>_0000.<fmt>, ...: the files of a restored animation, one per frame."""
  return [f"{stem}_{k:04d}.{fmt}" for k in range(count)]


# ----------------------------------------------------------------------------
# Subcommands


class RestoreJob(NamedTuple):
  """One input of `gdc restore` and the outputs it is written to (committed as one set)."""

  source: Path
  output: Path  # a height file, or a folder of frames when `frames_folder`
  frames_folder: bool
  mesh: Path | None = None
  preview: Path | None = None

  def outputs(self) -> list[tuple[str, Path]]:
    """(flag, path) of every output, for outputs.check_outputs."""
    extras = (("--mesh", self.mesh), ("--preview", self.preview))
    return [("-o", self.output)] + [(flag, path) for flag, path in extras if path is not None]


def _is_glob(pattern: str) -> bool:
  return any(c in pattern for c in "*?[") and not os.path.lexists(pattern)


def expand_inputs(patterns: Sequence[str]) -> tuple[list[Path], list[tuple[str, str]]]:
  """The input files of `gdc restore` IN...: (files, problems).

  A folder gives its files with one of input_policy.INPUT_EXTENSIONS (sorted, hidden
  files skipped, not recursive); a glob pattern that names no existing path
  is expanded (sorted, files only); anything else is taken as a file (a
  missing one fails when it is read). Files named twice are restored once.
  problems: (argument, '<argument>: <reason>') for a folder or glob that gives no file.
  """
  files, problems, seen = [], [], set()
  for pattern in patterns:
    path = Path(pattern)
    if path.is_dir():
      found = sorted(p for p in path.iterdir() if p.suffix.lower() in input_policy.INPUT_EXTENSIONS
                     and p.is_file() and not p.name.startswith("."))
      if not found:
        problems.append((pattern, f"{pattern}: folder has no image file "
                                  f"({', '.join(input_policy.INPUT_EXTENSIONS)})"))
    elif _is_glob(pattern):
      found = sorted(Path(p) for p in glob.glob(pattern) if os.path.isfile(p))
      if not found:
        problems.append((pattern, f"{pattern}: no file matches this pattern"))
    else:
      found = [path]
    for file in found:
      key = outputs.file_key(file)
      if key not in seen:
        seen.add(key)
        files.append(file)
  return files, problems


def _is_folder_name(output: str) -> bool:
  return output.endswith(("/", os.sep)) or Path(output).is_dir()


def _format_of(value: str, choices: tuple[str, ...], flag: str) -> str:
  """A format given as 'stl' or '.stl' to a batch's --mesh / --preview; refuses a file name."""
  fmt = value.lower().lstrip(".")
  if fmt not in choices:
    raise flags.CliError(f"{value}: with several inputs {flag} takes a format ({', '.join(choices)}), "
                   f"not a file name: each input IN gets OUTDIR/{{stem}}"
                   f"{'_preview' if flag == '--preview' else ''}.<format>")
  return fmt


def _bare_format(value: str | None, choices: tuple[str, ...]) -> str | None:
  """The format that a --mesh / --preview value names by itself ('stl', '.stl'), or None (a file)."""
  fmt = (value or "").lower().lstrip(".")
  return fmt if fmt in choices else None


def _single_job(source: Path, args) -> tuple[RestoreJob, Path | None]:
  """The job of one input file (`-o FILE`, a folder of frames, or -o OUTDIR/), and a folder to make.

  The folder is -o OUTDIR/ when it does not exist yet (made once every check passed). With
  -o OUTDIR/, --mesh FORMAT and --preview png name OUTDIR/<stem>.<FORMAT> and
  OUTDIR/<stem>_preview.png, as in a batch; a file name is taken as it is.
  """
  header = pictures.image_header(source)
  out, new_folder, folder = Path(args.output), None, None
  if header.frames == 1 and _is_folder_name(args.output):
    if not out.exists():
      new_folder = outputs.check_new_folder(out)
    folder, out = out, out / f"{source.stem}.{args.format or 'png'}"
  to_folder = header.frames > 1 or (header.format == "GIF"
                                    and out.suffix.lower() not in formats.HEIGHT_EXTENSIONS)
  if args.format and not to_folder and out.suffix.lower().replace("tiff", "tif") != f".{args.format}":
    raise flags.CliError(f"{out}: --format {args.format} differs from the output's extension; drop one")
  mesh, preview = (Path(v) if v else None for v in (args.mesh, args.preview))
  mesh_fmt, preview_fmt = _bare_format(args.mesh, MESH_FORMATS), _bare_format(args.preview, ("png",))
  named = []  # outputs named here from a format alone: OUTDIR/<stem>.<format>, as in a batch
  if (mesh_fmt or preview_fmt) and not to_folder:
    if folder is None:
      flag, value, example = (("--mesh", args.mesh, f"{out.stem}.{mesh_fmt}") if mesh_fmt else
                              ("--preview", args.preview, f"{out.stem}_preview.png"))
      raise flags.CliError(f"{value}: {flag} takes a file name with -o FILE (such as "
                     f"{out.with_name(example)}); a format alone names OUTDIR/<stem>"
                     f"{example[len(out.stem):]} with -o OUTDIR/")
    if mesh_fmt:
      mesh = folder / f"{source.stem}.{mesh_fmt}"
      named.append(mesh)
    if preview_fmt:
      preview = folder / f"{source.stem}_preview.png"
      named.append(preview)
  if to_folder:
    if mesh or preview:
      raise flags.CliError(f"{source}: --mesh and --preview take a single image, not {header.frames} "
                     "frames; restore the frames, then run `gdc mesh` / `gdc shade` on one")
    outputs.check_frames_folder(out, source, header.frames)
  elif new_folder is None:
    outputs.check_file_output(out, formats.HEIGHT_EXTENSIONS)
  for path, allowed in ((mesh, formats.MESH_EXTENSIONS), (preview, (".png",))):
    if path is not None and not (new_folder is not None and path in named):  # (no folder yet)
      outputs.check_file_output(path, allowed)
  return RestoreJob(source, out, to_folder, mesh, preview), new_folder


def _batch_job(source: Path, outdir: Path, args, mesh_fmt: str | None) -> RestoreJob:
  """The job of one input of a batch: outputs named after its stem in OUTDIR."""
  header = pictures.image_header(input_policy.check_input_path(source))
  stem = source.stem
  if header.frames > 1:
    if mesh_fmt or args.preview:
      raise flags.CliError(f"{source}: has {header.frames} frames; --mesh and --preview take single "
                     "images (restore it alone, then run `gdc mesh` / `gdc shade` on a frame)")
    return RestoreJob(source, outdir / stem, True)
  return RestoreJob(source, outdir / f"{stem}.{args.format or 'png'}", False,
                    outdir / f"{stem}.{mesh_fmt}" if mesh_fmt else None,
                    outdir / f"{stem}_preview.png" if args.preview else None)


def _check_job_outputs(job: RestoreJob) -> None:
  """Per input of a batch, after OUTDIR exists: no output is a folder (or a file for frames)."""
  if job.frames_folder:
    if job.output.exists() and not job.output.is_dir():
      raise flags.CliError(f"{job.output}: {job.source} has frames, which restore to a folder, "
                     "but this is a file")
    atomic.remove_stale_temporaries(job.output)
    return
  for _, path in job.outputs():
    outputs.check_file_output(path, None)  # names made of OUTDIR and a checked format


def _model_choice(args) -> str | Path:
  """The model of `gdc restore`: --checkpoint DIR (a Path: always a folder, also when it spells a
  shipped name), else --model (auto: by the input's bits and JPEG)."""
  return args.model if args.checkpoint is None else Path(args.checkpoint)


def _restore(gray: input_policy.GrayInput, args, source: Path, progress: bool,
             warn: Callable[[str], None]) -> np.ndarray:
  """Every frame's heights in full-scale gray levels (what write_height takes), by the one pipeline."""
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  try:
    restored, record = pipeline.restore(gray, model=_model_choice(args), refine=args.refine,
                                        ensemble=args.ensemble, tile=args.tile,
                                        batch_size=args.batch_size, progress=progress)
  except (model_folder.CheckpointError, FileNotFoundError) as e:
    hint = " (--checkpoint DIR names another model)" if args.checkpoint is None else ""
    if isinstance(e, FileNotFoundError) and str(args.checkpoint) in registry.SHIPPED_MODELS:
      hint = f" (--checkpoint takes a folder; --model {args.checkpoint} picks the shipped weights)"
    raise flags.ModelError(" ".join(str(e).split()) + hint) from e
  except ValueError as e:
    raise flags.CliError(f"{source}: {e}") from e
  if record.written_through and record.written_through != pipeline.PASSTHROUGH_REASON:
    warn(f"{source}: {record.written_through} (README, 'Bit depth and JPEG'); writing it "
         "through at full precision (--checkpoint DIR restores it with another model)")
  return gray.to_gray(restored)


def restore_job(job: RestoreJob, args, say: Callable[[str], None], progress: bool) -> None:
  """Reads, restores and writes one input (its outputs as one set); raises on failure."""
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top  (jax: start-up time)
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  source = job.source
  warn = lambda m: say(f"{flags.PROG}: warning: {m}")  # noqa: E731
  frames = input_policy.read_gray_input(source, force=args.force, max_pixels=args.max_pixels,
                                        warn=warn, wording=flags.WORDING, bits=args.bits)
  first = frames[0]
  shape = first.levels.shape
  if min(shape) < inference.MIN_SIDE:
    raise flags.CliError(f"{source}: image of {shape[1]}x{shape[0]} pixels is smaller than the "
                   f"minimum {inference.MIN_SIDE}x{inference.MIN_SIDE}")
  gray = input_policy.stack_frames(frames)
  if job.mesh:  # restored heights stay within the residual bound of their levels
    lowest = float(first.to_gray(gray.levels.min()))
    highest = float(first.to_gray(gray.levels.max()))
    through = pipeline.written_through(first, _model_choice(args))
    margin = 0.0 if through else first.gray_per_level * 0.5
    height_commands.check_relief_base(source, lowest - margin, args, highest + margin, shape)

  if job.frames_folder:
    names = frame_names(source.stem, len(frames), args.format or "png")
    with atomic.atomic_directory(job.output, merge=True) as staging:
      for name, frame in zip(names, _restore(gray, args, source, progress, warn)):
        formats.write_height(staging / name, frame, units=args.units)
    return
  outputs = job.outputs()
  with atomic.atomic_outputs([path for _, path in outputs]) as temps:
    temp_of = {flag: temp for (flag, _), temp in zip(outputs, temps)}
    restored = _restore(gray, args, source, progress, warn)[0]
    formats.write_height(temp_of["-o"], restored, units=args.units)
    if job.mesh:
      height_commands.write_relief(temp_of["--mesh"], restored, args, name=job.mesh)
    if job.preview:
      from gdc_jax.surfaces import shading  # pylint: disable=g-import-not-at-top  (jax: start-up time)

      try:
        image = shading.before_after(first.to_gray(gray.levels[0]), restored,
                                     mask=first.mask, **height_commands.shade_kwargs(args))
      except shading.ShadeError as e:
        raise height_commands.flag_error(job.preview, e, height_commands.SHADE_FLAGS) from e
      formats.write_png(temp_of["--preview"], image)


def _stderr(message: str) -> None:
  print(message, file=sys.stderr)


def cmd_restore(args) -> int:
  """gdc restore IN... -o OUT: restores 8-bit images (or each frame of an animation) to float heights."""
  if len(args.inputs) == 1 and not _is_glob(args.inputs[0]) and not Path(args.inputs[0]).is_dir():
    source = input_policy.check_input_path(args.inputs[0])
    job, new_folder = _single_job(source, args)
    outputs.check_outputs([("IN", source)], job.outputs(), folders=new_folder is None)
    if new_folder is not None:
      new_folder.mkdir()
    restore_job(job, args, _stderr, progress=not args.quiet)
    return 0
  return restore_batch(args)


def restore_batch(args) -> int:
  """Many inputs into -o OUTDIR/ (module docstring, "Many inputs"); 1 if any input failed."""
  outdir = Path(args.output)
  if not _is_folder_name(args.output):
    raise flags.CliError(f"{outdir}: several inputs (or a folder or glob) are written to a folder; "
                   f"give -o {args.output}/ "
                   "(an existing folder, or a new one with a trailing slash)")
  if not outdir.exists():
    outputs.check_new_folder(outdir)
  elif not outdir.is_dir():
    raise flags.CliError(f"{outdir}: is a file, not an output folder")
  elif not os.access(outdir, os.W_OK | os.X_OK):
    raise flags.CliError(f"{outdir}: output folder is not writable")
  mesh_fmt = _format_of(args.mesh, MESH_FORMATS, "--mesh") if args.mesh else None
  if args.preview:
    _format_of(args.preview, ("png",), "--preview")
  files, failed = expand_inputs(args.inputs)
  jobs = []
  for source in files:
    try:
      jobs.append(_batch_job(source, outdir, args, mesh_fmt))
    except (flags.CliError, atomic.FormatError) as e:
      failed.append((str(source), error_message(e, str(source))))
  outputs.check_outputs([("IN " + str(f), f) for f in files],
                [(f"the {_OUTPUT_NAMES[flag]} of {job.source}", path) for job in jobs
                 for flag, path in job.outputs()], folders=False)
  outdir.mkdir(exist_ok=True)

  say, bar = _stderr, None
  if not args.quiet and len(jobs) > 1:
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top

    bar = tqdm(total=len(jobs), desc="restore", unit="image", leave=False)
    say = lambda message: bar.write(message, file=sys.stderr)  # noqa: E731
  for _, message in failed:
    say(f"{flags.PROG}: error: {message}")
  done = 0
  try:
    for job in jobs:
      try:
        _check_job_outputs(job)
        restore_job(job, args, say, progress=False)
        done += 1
      except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
        if not errors.is_user_error(e) or isinstance(e, flags.ModelError):
          raise
        failed.append((str(job.source), error_message(e, str(job.source))))
        say(f"{flags.PROG}: error: {failed[-1][1]}")
      if bar is not None:
        bar.update()
  finally:
    if bar is not None:
      bar.close()
  total = done + len(failed)
  if failed:
    reasons = "; ".join(f"{name} ({_reason(message, name)})" for name, message in failed)
    _stderr(f"{flags.PROG}: restored {done} of {total} into {outdir}; failed: {reasons}")
    return errors.EXIT_ERROR
  if not args.quiet:
    _stderr(f"{flags.PROG}: restored {done} of {total} into {outdir}")
  return 0


_OUTPUT_NAMES = {"-o": "output", "--mesh": "mesh", "--preview": "preview"}


def _reason(message: str, name: str) -> str:
  """An error message without its leading '<name>: '."""
  return message[len(name) + 2:] if message.startswith(f"{name}: ") else message


def _add_mesh_options(parser) -> None:
  group = parser.add_argument_group("relief mesh")
  group.add_argument("--z-scale", type=flags.positive,
                     default=flags.LibraryDefault("surfaces.relief", "DEFAULT_Z_SCALE"),
                     help="mesh units per gray level, > 0 (default %(default)s)")
  group.add_argument("--base", type=flags.number(0),
                     default=flags.LibraryDefault("surfaces.relief", "DEFAULT_BASE"),
                     help="base thickness under level 0, mesh units, >= 0 (default %(default)s)")
  group.add_argument("--pixel-size", type=flags.positive,
                     default=flags.LibraryDefault("surfaces.relief", "DEFAULT_PIXEL_SIZE"),
                     help="mesh units between pixels, > 0 (default %(default)s)")
  group.add_argument("--max-error", type=flags.number(0), default=None,
                     help="largest vertical deviation of the mesh from the heights at any pixel, "
                          "in mesh z units (gray levels x --z-scale), >= 0; 0 keeps the full "
                          "grid (default gdc_jax.surfaces.relief.DEFAULT_MAX_ERROR_LEVELS "
                          "x --z-scale)")
  group.add_argument("--surface-only", action="store_true",
                     help="only the top surface, not a closed solid")


def _add_height_units_option(parser) -> None:
  parser.add_argument("--units", choices=formats.HEIGHT_UNITS, default=None,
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


class Command(NamedTuple):
  """A subcommand that another front end adds to `gdc` (gdc_jax.apps.main: `gdc app`)."""

  name: str
  help: str
  description: str
  add_arguments: Callable[[argparse.ArgumentParser], None]
  run: Callable[[argparse.Namespace], int]


def build_parser(commands: Sequence[Command] = ()) -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog=flags.PROG, description="Geometric decontouring of 8-bit height maps (GDCNet).")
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
  p.add_argument("--units", choices=formats.HEIGHT_UNITS, default="fraction",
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
  p.add_argument("--max-pixels", type=flags.number(1, integer=True), default=input_policy.DEFAULT_MAX_PIXELS,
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
  p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
  _add_mesh_options(p)
  _add_shade_options(p)
  p.set_defaults(func=cmd_restore)

  p = _height_command(sub, common, height_commands.cmd_mesh, "relief solid (or surface) of a height map",
                      ("M", "mesh (.stl, .ply, .obj, .off)"))
  _add_mesh_options(p)

  p = _height_command(sub, common, height_commands.cmd_displace,
                      "displace a base mesh by a height map through its UVs",
                      ("OUT", "displaced mesh (.obj keeps UVs; .stl, .ply, .off)"),
                      base=("BASE", "base mesh with UVs (.obj)"))
  p.add_argument("--amount", type=flags.positive, default=None,
                 help="displacement of the white level 255, mesh units, > 0 "
                      "(default 2%% of the base mesh's bounding-box diagonal)")
  p.add_argument("--subdivide", type=flags.number(0, height_commands.MAX_SUBDIVIDE, integer=True), default=0,
                 help=f"midpoint subdivision steps before displacing, x4 faces each, "
                      f"0..{height_commands.MAX_SUBDIVIDE} (default 0)")

  p = _height_command(sub, common, height_commands.cmd_shade, "lit rendering of a height map",
                      ("P.png", "rendering (.png)"))
  _add_shade_options(p)

  for command in commands:
    p = sub.add_parser(command.name, help=command.help, description=command.description,
                       parents=[common])
    command.add_arguments(p)
    p.set_defaults(func=command.run)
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
  p.add_argument("--max-pixels", type=flags.number(1, integer=True),
                 default=input_policy.DEFAULT_MAX_PIXELS,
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


def error_message(error: BaseException, subject: str) -> str:
  """One line '<file>: <reason>' for a known error; `subject` names the file if the error does not."""
  if isinstance(error, MemoryError):
    return (f"{subject}: out of memory; try a smaller input, --tile or --batch-size "
            "(or fewer --subdivide steps)")
  return errors.one_line(error, subject)


def main(argv: Sequence[str] | None = None, commands: Sequence[Command] = ()) -> int:
  """Runs `gdc` with argv (default sys.argv[1:]) and extra `commands`; returns the exit status.

  Ctrl-C exits 130 and SIGTERM 143 (the `with` blocks remove their
  temporaries on the way out); a known error is one line, exit 1.
  """
  args = build_parser(commands).parse_args(argv)

  def run() -> int:
    try:
      return args.func(flags.resolve_defaults(args))
    except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
      if not errors.is_user_error(e):
        raise
      raise _Reported(error_message(e, _subject(args))) from e

  return errors.handle(run, flags.PROG, errors.debug_requested(args.debug))


if __name__ == "__main__":
  sys.exit(main())
