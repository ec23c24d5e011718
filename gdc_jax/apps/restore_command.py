"""`gdc restore`: its inputs, its outputs as one set per input, the one restore, its report.

The command's behaviour (many inputs, file promises, exit status) is written
down in gdc_jax.apps.cli, which defines its flags and imports this module only
when the command runs (numpy, the files layer and, in :func:`restore_job`, jax
load here, not for `--help`).

What it says on stderr: each written output on a line of its own
(``gdc: wrote relief.exr (512×512, 8-bit → float32 EXR, model default, 1.9 s)``),
then, for many inputs, a summary; warnings and one-line errors as they come;
a progress bar only on a terminal. -q keeps only warnings, errors and the
summary of a batch that failed.
"""

from __future__ import annotations

import glob
import os
import sys
import time
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

from gdc_jax import errors
from gdc_jax.apps import flags
from gdc_jax.apps import height_commands
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import input_policy
from gdc_jax.files import outputs
from gdc_jax.files import pictures
from gdc_jax.restoration import model_folder
from gdc_jax.restoration import registry

# How the input policy's messages name this command's flags.
WORDING = input_policy.Wording(bits="--bits {bits}", bits_hint="--bits N to say otherwise",
                               force_hint="use --force to {action} and restore",
                               max_pixels="--max-pixels")
MESH_FORMATS = tuple(ext[1:] for ext in formats.MESH_EXTENSIONS)
# What each height format holds, for the report line ("8-bit → float32 EXR").
OUTPUT_KINDS = {".png": "16-bit PNG", ".exr": "float32 EXR", ".tif": "float32 TIFF",
                ".tiff": "float32 TIFF", ".npy": "float32 .npy"}


def frame_names(stem: str, count: int, fmt: str) -> list[str]:
  """<stem>_0000.<fmt>, ...: the files of a restored animation, one per frame."""
  return [f"{stem}_{k:04d}.{fmt}" for k in range(count)]


# ----------------------------------------------------------------------------
# Jobs: each input and its outputs, checked before any work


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


# ----------------------------------------------------------------------------
# Restoring and writing


def _model_choice(args) -> str | Path:
  """The model of `gdc restore`: --checkpoint DIR (a Path: always a folder, also when it spells a
  shipped name), else --model (auto: by the input's bits and JPEG)."""
  return args.model if args.checkpoint is None else Path(args.checkpoint)


def _restore(gray: input_policy.GrayInput, args, source: Path, progress: bool,
             warn: Callable[[str], None]):
  """(every frame's heights in full-scale gray levels, what write_height takes; the pipeline's
  Record), by the one pipeline."""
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
    # The input policy said what it found (its bits); this says the one thing done with it.
    warn(f"{source}: not restored, written through at full precision: {record.written_through} "
         "(docs/usage/gdc.md, 'Bit depth and JPEG'; --model bitdepth restores it all the same, "
         "--checkpoint DIR with another model)")
  return gray.to_gray(restored), record


def _input_text(gray: input_policy.GrayInput) -> str:
  """What the input held, for the report line: '8-bit', '10-bit', '8-bit JPEG', '16-bit', 'float'."""
  if gray.passthrough:
    return "16-bit" if gray.bits == 16 else "float"
  return f"{gray.bits}-bit" + (" JPEG" if gray.jpeg else "")


def _done_text(record) -> str:
  """What the one restore did, for the report line (pipeline.Record)."""
  if record.written_through:
    return "written through (not restored)"
  done = [f"model {record.model}"]
  if record.ensemble:
    done.append("self-ensemble")
  if record.refine_weight:
    done.append(f"refined (λ {record.refine_weight:g})")
  if record.jpeg_projected:
    done.append("projected onto the JPEG's DCT cells")
  return ", ".join(done)


def restore_job(job: RestoreJob, args, say: Callable[[str], None], progress: bool) -> None:
  """Reads, restores and writes one input (its outputs as one set); raises on failure.

  say: prints a line (stderr, or above a batch's progress bar): the warnings
  and, unless args.quiet, one report line per output once all are in place.
  """
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top  (jax: start-up time)
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  start = time.perf_counter()
  source = job.source
  warn = lambda m: say(f"{flags.PROG}: warning: {m}")  # noqa: E731
  frames = input_policy.read_gray_input(source, force=args.force, max_pixels=args.max_pixels,
                                        warn=warn, wording=WORDING, bits=args.bits)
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
      restored, record = _restore(gray, args, source, progress, warn)
      for name, frame in zip(names, restored):
        formats.write_height(staging / name, frame, units=args.units)
    if not args.quiet:
      kind = OUTPUT_KINDS[f".{args.format or 'png'}"]
      say(flags.wrote(f"{job.output}{os.sep}", f"{len(frames)} frames of {flags.size_text(shape)}, "
                      f"{_input_text(first)} → {kind} files, {_done_text(record)}, "
                      f"{flags.seconds_text(time.perf_counter() - start)}"))
    return
  outputs = job.outputs()
  lines = []
  with atomic.atomic_outputs([path for _, path in outputs]) as temps:
    temp_of = {flag: temp for (flag, _), temp in zip(outputs, temps)}
    restored, record = _restore(gray, args, source, progress, warn)
    restored = restored[0]
    formats.write_height(temp_of["-o"], restored, units=args.units)
    lines.append(flags.wrote(job.output, f"{flags.size_text(shape)}, {_input_text(first)} → "
                             f"{OUTPUT_KINDS[job.output.suffix.lower()]}, {_done_text(record)}, "
                             f"{flags.seconds_text(time.perf_counter() - start)}"))
    if job.mesh:
      step = time.perf_counter()
      vertices, faces = height_commands.write_relief(temp_of["--mesh"], restored, args,
                                                     name=job.mesh)
      lines.append(flags.wrote(job.mesh, height_commands.mesh_text(vertices, faces, args)
                               + f", {flags.seconds_text(time.perf_counter() - step)}"))
    if job.preview:
      from gdc_jax.surfaces import shading  # pylint: disable=g-import-not-at-top  (jax: start-up time)

      step = time.perf_counter()
      try:
        image = shading.before_after(first.to_gray(gray.levels[0]), restored, mask=first.mask,
                                     labels=(f"before: {_input_text(first)} input",
                                             "after: restored" if not record.written_through
                                             else "after: written through"),
                                     **height_commands.shade_kwargs(args))
      except shading.ShadeError as e:
        raise height_commands.flag_error(job.preview, e, height_commands.SHADE_FLAGS) from e
      formats.write_png(temp_of["--preview"], image)
      lines.append(flags.wrote(job.preview, f"lit before / after, {flags.size_text(image.shape)}, "
                               f"{flags.seconds_text(time.perf_counter() - step)}"))
  if not args.quiet:
    for line in lines:
      say(line)


def run(args) -> int:
  """`gdc restore` (gdc_jax.apps.cli.cmd_restore): one input, or many into a folder."""
  if len(args.inputs) == 1 and not _is_glob(args.inputs[0]) and not Path(args.inputs[0]).is_dir():
    source = input_policy.check_input_path(args.inputs[0])
    job, new_folder = _single_job(source, args)
    outputs.check_outputs([("IN", source)], job.outputs(), folders=new_folder is None)
    if new_folder is not None:
      new_folder.mkdir()
    restore_job(job, args, flags.say, progress=flags.show_progress(args.quiet))
    return 0
  return restore_batch(args)


def restore_batch(args) -> int:
  """Many inputs into -o OUTDIR/ (gdc_jax.apps.cli, "Many inputs"); 1 if any input failed."""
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
      failed.append((str(source), flags.error_message(e, str(source))))
  outputs.check_outputs([("IN " + str(f), f) for f in files],
                [(f"the {_OUTPUT_NAMES[flag]} of {job.source}", path) for job in jobs
                 for flag, path in job.outputs()], folders=False)
  outdir.mkdir(exist_ok=True)

  say, bar = flags.say, None
  if flags.show_progress(args.quiet) and len(jobs) > 1:
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top

    bar = tqdm(total=len(jobs), desc="restore", unit="image", leave=False)
    say = lambda message: bar.write(message, file=sys.stderr)  # noqa: E731  (above the bar)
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
        failed.append((str(job.source), flags.error_message(e, str(job.source))))
        say(f"{flags.PROG}: error: {failed[-1][1]}")
      if bar is not None:
        bar.update()
  finally:
    if bar is not None:
      bar.close()
  total = done + len(failed)
  if failed:
    reasons = "; ".join(f"{name} ({_reason(message, name)})" for name, message in failed)
    flags.say(f"{flags.PROG}: restored {done} of {total} into {outdir}; failed: {reasons}")
    return errors.EXIT_ERROR
  if not args.quiet:
    flags.say(f"{flags.PROG}: restored {done} of {total} into {outdir}")
  return 0


_OUTPUT_NAMES = {"-o": "output", "--mesh": "mesh", "--preview": "preview"}


def _reason(message: str, name: str) -> str:
  """An error message without its leading '<name>: '."""
  return message[len(name) + 2:] if message.startswith(f"{name}: ") else message
