"""`gdc app`: a local web page to restore height maps without a terminal.

    gdc app [--host 127.0.0.1] [--port 7860] [--max-upload-mb 64] [--max-pixels N]
            [--max-triangles N]

Drop a picture (8/16-bit PNG, TIFF, JPEG, GIF, BMP); the page says what it
found (size, bit depth, format), restores it with gdc_jax.restore and shows
the lit input beside the lit restored surface (a before/after slider, lit by
gdc_jax.surfaces.shading.shade), a zoomed crop where the terraces show most,
and downloads, enabled once a result's files are written: float EXR and TIFF
(fractions 0..1 of full scale, recorded, as `gdc restore` writes them),
16-bit PNG, and a simplified STL relief (gdc_jax.surfaces.relief). A new
upload, a rerun or clearing the upload first clears the previous result.

Built with Gradio, an optional extra (`pip install 'gdc_jax[app]'`):
nothing imports gradio but the functions here that build or serve the page,
so `import gdc_jax.apps.app` and the core install stay without it.

What the server promises:
  * it binds 127.0.0.1 unless a host is given; no share link, no analytics;
  * uploads above max_upload_mb are refused (HTTP 413, by Gradio);
  * a bad file (truncated, RGB, above max_pixels, not an image) or setting
    gets a one-line message on the page and one line on the server's
    console (no traceback), and the server keeps running;
  * an STL has at most max_triangles (MAX_STL_TRIANGLES, about 100 MB): a
    larger relief is refused before it is made, naming the max error that fits;
  * files are served only from the app's own temporary folder (Gradio's
    cache, pointed there): uploads and results live in it, each result set
    in a folder of its own that goes when the next result of the session
    arrives (or the upload is cleared), an hour after it came
    (RESULT_TTL_S, also when the visitor has left), all of it when the
    server stops; an upload leaves no other file.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from gdc_jax import errors
from gdc_jax.apps import app_flags
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.files import input_policy
from gdc_jax.restoration import registry

# The page's flags and their defaults live in app_flags (no numpy: `gdc app --help` is quick).
DEFAULT_HOST = app_flags.DEFAULT_HOST
DEFAULT_PORT = app_flags.DEFAULT_PORT
DEFAULT_MAX_UPLOAD_MB = app_flags.DEFAULT_MAX_UPLOAD_MB
DEFAULT_MAX_PIXELS = app_flags.DEFAULT_MAX_PIXELS
MAX_STL_TRIANGLES = app_flags.MAX_STL_TRIANGLES
STL_BYTES_PER_TRIANGLE = app_flags.STL_BYTES_PER_TRIANGLE
add_arguments = app_flags.add_arguments
RESULT_TTL_S = 3600  # a session's result (and Gradio's cached files) go an hour after they came
CROP_SIDE = 96  # pixels of the zoomed crop, before enlarging
CROP_DISPLAY = 384  # about this many screen pixels per crop side (nearest-neighbour enlargement)
WRITING = "Writing the files…"  # status while on_files runs
SLIDER_MAX_HEIGHT = 420  # screen pixels: the downloads under the slider show on a 1280×800 screen
# How the input policy's messages name this page's choices.
WORDING = input_policy.Wording(bits="{bits} bits (\"Bits of the input\")",
                               bits_hint="choose \"Bits of the input\" to say otherwise",
                               force_hint="", max_pixels="the page's limit of")
BITS_CHOICES = ("auto",) + tuple(str(b) for b in range(1, 17))
ELEM = dict(upload="upload", info="info", status="status", slider="before-after",
            crop="crop", exr="download-exr", png="download-png", tif="download-tif",
            stl="download-stl")  # elem_id of the page's parts (tests find them by these)


# ----------------------------------------------------------------------------
# The work of one upload: plain functions of arrays and files, no gradio


class Upload(NamedTuple):
  """An uploaded picture read by the input policy (input_policy.read_gray_input), first frame only."""

  name: str  # the file name as uploaded, for messages
  gray: input_policy.GrayInput  # levels, mask, bits, jpeg, ... (see input_policy.GrayInput)
  format: str  # as decoded: 'PNG', 'JPEG', ...
  warnings: tuple[str, ...]


def model_choices() -> list[str]:
  """The page's model menu: "auto" (restore picks by the input), then the shipped models."""
  return list(registry.MODEL_CHOICES)


def read_upload(path: str | os.PathLike, *, bits: int | None = None,
                max_pixels: int = DEFAULT_MAX_PIXELS) -> Upload:
  """Reads an uploaded file as levels to restore (input_policy.read_gray_input), messages naming its name.

  bits: the effective bits of the data; None: detected.

  Raises:
    atomic.FormatError (input_policy.InputError): not an image, truncated, color, too large,
      an animation (the page takes one picture), bits that do not fit, ...;
      str() names the file by its uploaded name, not the server's path.
  """
  path = Path(path)
  notes: list[str] = []
  try:
    header = pictures.image_header(input_policy.check_input_path(path))  # by name first
    if header.frames > 1:
      raise input_policy.InputError(f"{path}: has {header.frames} frames; the page takes one picture "
                          "(restore animations with `gdc restore`)")
    gray = input_policy.read_gray_input(path, max_pixels=max_pixels, bits=bits, warn=notes.append,
                                        wording=WORDING)[0]
  except atomic.FormatError as e:
    raise type(e)(_named(str(e), path)) from e
  return Upload(path.name, gray, header.format, tuple(_named(n, path) for n in notes))


def _named(message: str, path: Path) -> str:
  """A message with the server's path of an upload replaced by the file's own name."""
  return " ".join(message.replace(str(path), path.name).split())


def depth_name(upload: Upload) -> str:
  """The upload's data as the page names it: "10-bit", or "floating-point" (no bit depth)."""
  return f"{upload.gray.bits}-bit" if upload.gray.bits else "floating-point"


def describe(upload: Upload) -> str:
  """Markdown: what was detected in the upload, each thing once.

  "**name**: 512×512 px, 10-bit PNG[, alpha mask (N valid pixels)]", then a
  line per note of the input policy (without the file's name) and, when
  "auto" writes the upload through for its bits, a line saying so and why (the
  policy's own note says it for data above 8-bit precision).
  """
  rows, cols = upload.gray.levels.shape
  parts = [f"**{upload.name}**: {cols}×{rows} px, {depth_name(upload)} {upload.format}"]
  if upload.gray.mask is not None:
    parts.append(f"alpha mask ({int(upload.gray.mask.sum())} valid pixels)")
  notes = [n.removeprefix(f"{upload.name}: ") for n in upload.warnings]
  through = written_through(upload)
  if through and not upload.gray.passthrough:
    notes.append(f"written through unchanged ({through})")
  return "\n".join([", ".join(parts)] + [f"- {n}" for n in notes])


def slider_label(upload: Upload | None = None) -> str:
  """The before/after slider's label: "Lit: 10-bit input | restored" (by the upload's depth)."""
  if upload is None:
    return "Lit: input | restored"
  return (f"Lit: {depth_name(upload)} input | "
          f"{'written through' if written_through(upload) else 'restored'}")


class PageError(errors.UserError):
  """A refusal of the page's (an option or a restore the model cannot take); str() is one line."""


def written_through(upload: Upload) -> str | None:
  """Why the upload's heights are written through unrestored under "auto", or None (restored).

  The one rule of gdc_jax.restoration.pipeline.written_through, as `gdc restore` applies it.
  """
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)
  return pipeline.written_through(upload.gray, registry.AUTO)


def restore_upload(upload: Upload, *, model: str = registry.AUTO, ensemble: bool = False,
                   progress: bool = False) -> np.ndarray:
  """float32 [H, W] restored heights in full-scale gray levels (what write_height takes).

  The one restore (gdc_jax.restoration.pipeline.restore) of the upload's
  levels: by its bits, the JPEG model for a JPEG under "auto", or the levels
  themselves when written through.
  """
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)
  try:
    restored, _ = pipeline.restore(upload.gray, model=model, ensemble=ensemble, progress=progress)
  except ValueError as e:
    if errors.is_user_error(e):
      raise
    raise PageError(_named(f"{upload.name}: {e}", Path(upload.name))) from e
  return upload.gray.to_gray(restored)


def lit(height_gray, mask=None, *, exaggeration: float = 1.0, azimuth_deg: float | None = None,
        elevation_deg: float | None = None) -> np.ndarray:
  """uint8 [H, W] lit rendering of heights (gdc_jax.surfaces.shading.shade, display gamma)."""
  from gdc_jax.surfaces import shading  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  light = {}
  if azimuth_deg is not None:
    light["azimuth_deg"] = azimuth_deg
  if elevation_deg is not None:
    light["elevation_deg"] = elevation_deg
  return shading.to_uint8(shading.shade(np.asarray(height_gray, np.float32), mask=mask,
                                        z_scale=exaggeration, **light))


def terrace_window(before: np.ndarray, after: np.ndarray, side: int) -> tuple[int, int, int]:
  """(row, col, s): the s×s window (s = min(side, H, W)) where the renderings differ most.

  argmax over windows of Σ |before − after|, by an integral image; the lit
  8-bit input differs from the lit restoration where its terraces show.
  """
  diff = np.abs(before.astype(np.float64) - after.astype(np.float64))
  s = min(side, *diff.shape)
  table = np.pad(diff.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
  sums = table[s:, s:] - table[:-s, s:] - table[s:, :-s] + table[:-s, :-s]
  row, col = np.unravel_index(int(np.argmax(sums)), sums.shape)
  return int(row), int(col), s


def zoomed_crop(before: np.ndarray, after: np.ndarray, side: int = CROP_SIDE,
                display: int = CROP_DISPLAY) -> np.ndarray:
  """uint8 [k·s, 2·k·s + gap]: the terrace window of both renderings, enlarged k× (nearest)."""
  from gdc_jax.surfaces import shading  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  row, col, s = terrace_window(before, after, side)
  k = max(1, display // s)
  crops = [np.repeat(np.repeat(im[row:row + s, col:col + s], k, 0), k, 1) for im in (before, after)]
  return shading.side_by_side(*crops)


def safe_stem(name: str) -> str:
  """A file stem made of [A-Za-z0-9_.-] only (outputs are named after the upload)."""
  return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(name).stem).strip("._") or "height"


def write_heights(folder: Path, stem: str, restored: np.ndarray) -> dict[str, Path]:
  """The height downloads in `folder`: {'exr', 'png', 'tif'} → path (formats.write_height, atomic)."""
  paths = {"exr": folder / f"{stem}_restored.exr", "png": folder / f"{stem}_restored_16bit.png",
           "tif": folder / f"{stem}_restored.tif"}
  for path in paths.values():  # a 16-bit PNG is gray·257 whatever the units
    formats.write_height(path, restored, units="fraction")
  return paths


# How the page's mesh fields are named in its messages (relief.ReliefError.parameter).
MESH_FIELDS = {"z_scale": "z-scale", "base": "base"}


def write_stl(path: Path, restored: np.ndarray, *, z_scale: float | None = None,
              base: float | None = None, max_error: float | None = None,
              max_triangles: int = MAX_STL_TRIANGLES) -> Path:
  """A closed, simplified relief solid of the heights (gdc_jax.surfaces.relief) as STL.

  z_scale, base: None: relief's defaults. max_error: mesh z units (gray
  levels × z_scale); None: relief.DEFAULT_MAX_ERROR_LEVELS × z_scale.
  max_triangles: the page's budget; a larger mesh is refused (PageError naming
  the max error that fits), by its estimate (check_mesh_budget) before it is
  made and by its count before it is written.
  """
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  z_scale = relief.DEFAULT_Z_SCALE if z_scale is None else z_scale
  base = relief.DEFAULT_BASE if base is None else base
  lowest = float(np.min(restored))
  if base + z_scale * lowest <= 0:
    raise PageError(f"base {base:g} leaves no solid under the lowest point "
                    f"(z = {base + z_scale * lowest:g}); raise the base")
  check_mesh_budget(restored, z_scale, relief.max_error(max_error, z_scale), max_triangles)
  try:  # a mesh that float32 cannot hold (a base of 1e308) is refused, naming the field
    vertices, faces = relief.relief_solid(restored, z_scale=z_scale, base=base,
                                          max_error=relief.max_error(max_error, z_scale))
  except relief.ReliefError as e:
    raise PageError(e.named(MESH_FIELDS.get(e.parameter, e.parameter))) from e
  if len(faces) > max_triangles:  # the estimate was low: still nothing written
    raise PageError(_over_budget(restored, z_scale, relief.max_error(max_error, z_scale),
                                 len(faces), max_triangles, "has"))
  formats.write_mesh(path, vertices, faces)
  return path


def error_message(error: BaseException) -> str:
  """One line for a user error (errors.is_user_error, errors.one_line)."""
  return errors.one_line(error, "gdc app")


def refusal(error: BaseException) -> str:
  """The one line of a refused request (error_message), also logged on the server's console.

  One line on stderr instead of Gradio's traceback: the error is the user's.
  """
  message = error_message(error)
  print(f"gdc app: refused: {message}", file=sys.stderr, flush=True)
  return message


# ----------------------------------------------------------------------------
# The mesh budget: triangles of a relief before it is made


def _over_budget(height_gray, z_scale: float, max_error: float, faces: int, max_triangles: int,
                 verb: str = "would have about") -> str:
  """The message of a relief over the page's budget, with the max error that fits."""
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  fits = relief.fitting_max_error(height_gray, z_scale, max_error, max_triangles)
  advice = (f"a Max error of {fits:g} (mesh z units) fits" if fits is not None
            else "the image is too large for a mesh on this page")
  return (f"the relief {verb} {faces:,} triangles (about "
          f"{faces * STL_BYTES_PER_TRIANGLE / 1e6:,.0f} MB of STL) at max error {max_error:g}, "
          f"over the page's limit of {max_triangles:,} triangles; {advice}, or mesh the "
          "downloaded EXR with `gdc mesh --max-error`")


def check_mesh_budget(height_gray, z_scale: float, max_error: float,
                      max_triangles: int = MAX_STL_TRIANGLES) -> None:
  """Refuses (PageError) a relief whose relief.faces_estimate exceeds max_triangles.

  max_error: mesh z units. A z_scale or max_error that relief itself refuses
  (not a finite number > 0, resp. >= 0) is left to relief to name.
  """
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  if not (np.isfinite(z_scale) and z_scale > 0 and np.isfinite(max_error) and max_error >= 0):
    return
  if relief.faces_estimate(height_gray, 0.0) <= max_triangles:  # even the full grid fits
    return
  estimate = relief.faces_estimate(height_gray, max_error / z_scale)
  if estimate > max_triangles:
    raise PageError(_over_budget(height_gray, z_scale, max_error, estimate, max_triangles))


# ----------------------------------------------------------------------------
# The page's inputs as the browser sends them (the events do not preprocess)

# (lowest, highest) of the light sliders, also checked in what the page is sent.
LIGHT_RANGES = dict(azimuth=(0.0, 360.0), elevation=(1.0, 90.0), exaggeration=(0.1, 10.0))
LIGHT_LABELS = dict(azimuth="Light azimuth", elevation="Light elevation",
                    exaggeration="Height exaggeration")


def upload_path(value: Any) -> str | None:
  """The server path of an upload: Gradio's file payload ({"path": ...}), a path, or None."""
  if isinstance(value, dict):
    value = value.get("path")
  if value is None or value == "":
    return None
  if not isinstance(value, (str, os.PathLike)):
    raise PageError(f"the upload is not a file (got {type(value).__name__})")
  return os.fspath(value)


def page_choice(value: Any, choices, label: str) -> str:
  """`value` if it is one of a menu's choices; else PageError naming the menu."""
  if not isinstance(value, str) or value not in choices:
    raise PageError(f"\"{label}\" is one of {', '.join(choices)}, not {value!r}")
  return value


def page_flag(value: Any, label: str) -> bool:
  """A checkbox's value (a bool); else PageError naming the box."""
  if not isinstance(value, bool):
    raise PageError(f"\"{label}\" is on or off (true or false), not {value!r}")
  return value


def page_number(value: Any, label: str, low: float | None = None, high: float | None = None,
                empty: bool = False) -> float | None:
  """A number field's or slider's value as a float in [low, high]; None for an empty field
  where `empty` allows it; else PageError naming the field and the value."""
  if value is None or (isinstance(value, str) and not value.strip()):
    if empty:
      return None
    raise PageError(f"\"{label}\" needs a number")
  try:
    if isinstance(value, bool):
      raise TypeError
    number = float(value)
  except (TypeError, ValueError, OverflowError):
    raise PageError(f"\"{label}\" must be a number, not {value!r}") from None
  if not np.isfinite(number):
    raise PageError(f"\"{label}\" {number:g} is not a finite number")
  if (low is not None and number < low) or (high is not None and number > high):
    bounds = f"lie in {low:g}..{high:g}" if high is not None else f"be >= {low:g}"
    raise PageError(f"\"{label}\" {number:g} must {bounds}")
  return number


def page_light(azimuth: Any, elevation: Any, exaggeration: Any) -> tuple[float, float, float]:
  """(azimuth, elevation, exaggeration) of the light sliders, checked (page_number, LIGHT_RANGES)."""
  values = dict(azimuth=azimuth, elevation=elevation, exaggeration=exaggeration)
  return tuple(page_number(values[k], LIGHT_LABELS[k], *LIGHT_RANGES[k]) for k in values)


def page_mesh_settings(z_scale: Any, base: Any, max_error: Any) -> dict[str, float | None]:
  """write_stl's z_scale, base and max_error from the STL fields: numbers, base and max
  error >= 0 (relief checks the rest); empty: the defaults."""
  return dict(z_scale=page_number(z_scale, "z-scale", empty=True),
              base=page_number(base, "Base thickness", 0.0, empty=True),
              max_error=page_number(max_error, "Max error", 0.0, empty=True))


# ----------------------------------------------------------------------------
# The page (gradio)


def build_app(root: str | os.PathLike, *, max_pixels: int = DEFAULT_MAX_PIXELS,
              max_upload_mb: float = DEFAULT_MAX_UPLOAD_MB,
              max_triangles: int = MAX_STL_TRIANGLES):
  """The Gradio Blocks of the page; results are written under `root` (the app's own folder).

  Events: an upload (or the settings' Restore button, to rerun with new ones) first
  clears the previous result from the page (on_reset: texts, pictures,
  downloads disabled), then shows what was detected and restores (on_restore),
  then writes the files (on_files) and enables their downloads (on_ready); clearing the
  upload clears the result (on_reset); the light and exaggeration re-light
  without restoring; the mesh settings remake the STL.
  """
  import gradio as gr  # pylint: disable=g-import-not-at-top  (the app extra)
  from PIL import Image  # pylint: disable=g-import-not-at-top
  from gdc_jax.surfaces import relief  # pylint: disable=g-import-not-at-top  (jax: start-up time)
  from gdc_jax.surfaces import shading  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  root = Path(root)
  kinds = Image.registered_extensions()  # .tif and .tiff are both TIFF: each named once
  accepted = ", ".join(dict.fromkeys(kinds[e] for e in input_policy.INPUT_EXTENSIONS))

  # The events take their inputs as the browser sent them (preprocess=False) and check them
  # here (page_choice, page_number, ...): a refusal is the page's one line, and one line on
  # the console (refusal), not the traceback of a gradio.Error; and gr.File's preprocessing,
  # which leaves an empty temporary file in the cache per call, never runs.

  def on_reset(state):
    """No result on the page: texts and pictures cleared, downloads disabled, the files gone."""
    _discard(state, root)
    return ("", "", gr.update(value=None, label=slider_label()), None) + (
        gr.update(value=None, interactive=False),) * 4 + (None,)

  def on_ready(*downloads):
    """The download buttons enabled where they have a file (after on_files or on_mesh)."""
    return tuple(gr.update(interactive=d is not None) for d in downloads)

  def on_restore(path, model, bits, ensemble, azimuth, elevation, exaggeration, state,
                 progress=gr.Progress(track_tqdm=True)):
    """Reads, restores and lights an upload; the files follow in on_files."""
    _discard(state, root)
    no_result = (None,) * 7  # slider, crop, 4 downloads, state
    start, info = time.perf_counter(), ""
    try:
      path = upload_path(path)
      if path is None:
        return ("", "Drop a height map above.") + no_result
      model = page_choice(model, model_choices(), "Model")
      bits = page_choice(bits, BITS_CHOICES, "Bits of the input")
      ensemble = page_flag(ensemble, "Self-ensemble")
      light = page_light(azimuth, elevation, exaggeration)
      progress(0.0, desc="reading")
      upload = read_upload(path, bits=None if bits == "auto" else int(bits),
                           max_pixels=max_pixels)
      info = describe(upload)
      progress(0.1, desc="restoring")
      restored = restore_upload(upload, model=model, ensemble=ensemble, progress=True)
      progress(0.9, desc="lighting")
      before, after = _lit_pair(upload, restored, *light)
    except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
      if not errors.is_user_error(e):
        raise
      return (info, f"**Error:** {refusal(e)}") + no_result
    done = "Written through" if written_through(upload) else "Restored"
    status = f"{done} in {time.perf_counter() - start:.1f} s. {WRITING}"
    state = dict(upload=upload, restored=restored,
                 folder=tempfile.mkdtemp(prefix="result-", dir=root))
    pair = gr.update(value=(before, after), label=slider_label(upload))
    return (info, status, pair, zoomed_crop(before, after)) + (None,) * 4 + (state,)

  def on_light(state, azimuth, elevation, exaggeration):
    """Re-lights the last result (no restore); a refused light leaves the pictures as they are."""
    if not state:
      return None, None
    try:
      before, after = _lit_pair(state["upload"], state["restored"],
                                *page_light(azimuth, elevation, exaggeration))
    except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
      if not errors.is_user_error(e):
        raise
      refusal(e)
      return gr.skip(), gr.skip()
    return (before, after), zoomed_crop(before, after)

  def on_files(state, z_scale, base, max_error, status):
    """The downloads of a restored upload: EXR, 16-bit PNG, TIFF, then the STL."""
    if not state:
      return None, None, None, None, status
    try:
      files = write_heights(Path(state["folder"]), safe_stem(state["upload"].name),
                            state["restored"])
    except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
      if not errors.is_user_error(e):
        raise
      return None, None, None, None, f"{str(status or '').split(WRITING)[0]}**Error:** {refusal(e)}"
    stl, status = on_mesh(state, z_scale, base, max_error, status)
    return str(files["exr"]), str(files["png"]), str(files["tif"]), stl, status

  def on_mesh(state, z_scale, base, max_error, status):
    """The STL download of a restored upload, per the mesh settings."""
    if not state:
      return None, status
    status = str(status or "").split(WRITING)[0].split(" **STL:**")[0]
    status = status.removesuffix(" Files ready.").rstrip()
    path = Path(state["folder"]) / f"{safe_stem(state['upload'].name)}_relief.stl"
    try:
      write_stl(path, state["restored"], **page_mesh_settings(z_scale, base, max_error),
                max_triangles=max_triangles)
    except Exception as e:  # pylint: disable=broad-except  (known kinds only; others re-raised)
      if not errors.is_user_error(e):
        raise
      return None, f"{status} **STL:** {refusal(e)}"
    return str(path), f"{status} Files ready."

  with gr.Blocks(title="gdc: decontour height maps", analytics_enabled=False,
                 delete_cache=(RESULT_TTL_S, RESULT_TTL_S)) as demo:
    gr.Markdown(f"## gdc — restore 8-bit height maps\nDrop a height map ({accepted}; at most "
                f"{max_upload_mb:g} MB and {max_pixels / 1e6:.1f} megapixels): it is restored at "
                "once and shown lit, before and after.")
    # A session's result: its folder goes with the next result, the upload's Clear, or an
    # hour after it came (also when the visitor has left: Gradio then deletes the state).
    state = gr.State(None, time_to_live=RESULT_TTL_S,
                     delete_callback=lambda previous: _discard(previous, root))
    with gr.Row():
      with gr.Column(scale=1, min_width=300):
        upload = gr.File(label="Height map", file_types=list(input_policy.INPUT_EXTENSIONS),
                         type="filepath", elem_id=ELEM["upload"])
        info = gr.Markdown(elem_id=ELEM["info"])
        status = gr.Markdown(elem_id=ELEM["status"])
        # Closed: an upload restores with "auto" at once, and on a phone the result comes
        # right after the upload's lines instead of after the settings.
        with gr.Accordion("Model, bits of the input, ensemble", open=False):
          choices = model_choices()
          model = gr.Dropdown(choices, value=choices[0], label="Model")
          bits = gr.Dropdown(list(BITS_CHOICES), value="auto", label="Bits of the input")
          ensemble = gr.Checkbox(False, label="Self-ensemble (8 flips/rotations, ~8× slower)")
          run = gr.Button("Restore with these settings", variant="primary")
        with gr.Accordion("Preview light", open=False):
          azimuth = gr.Slider(*LIGHT_RANGES["azimuth"], value=shading.DEFAULT_AZIMUTH_DEG,
                              step=5, label="Light azimuth (degrees, counter-clockwise from +x)")
          elevation = gr.Slider(*LIGHT_RANGES["elevation"], value=shading.DEFAULT_ELEVATION_DEG,
                                step=1, label="Light elevation (degrees)")
          exaggeration = gr.Slider(*LIGHT_RANGES["exaggeration"], value=1.0, step=0.1,
                                   label="Height exaggeration")
        with gr.Accordion("STL mesh", open=False):
          z_scale = gr.Number(relief.DEFAULT_Z_SCALE, minimum=0.001,
                              label="z-scale (mesh units per gray level)")
          base = gr.Number(relief.DEFAULT_BASE, minimum=0, label="Base thickness (mesh units)")
          max_error = gr.Number(None, minimum=0, label="Max error (mesh z units; empty: "
                                f"{relief.DEFAULT_MAX_ERROR_LEVELS:g} × z-scale, 0: full grid)")
      with gr.Column(scale=2, min_width=300):
        # The downloads right under the result: on a 1280×800 screen, both above the fold.
        slider = gr.ImageSlider(label=slider_label(), type="numpy", format="png",
                                elem_id=ELEM["slider"], interactive=False,
                                max_height=SLIDER_MAX_HEIGHT)
        with gr.Row():  # disabled until a result's files are written (on_ready)
          exr = gr.DownloadButton("EXR (float)", elem_id=ELEM["exr"], interactive=False)
          png = gr.DownloadButton("PNG (16-bit)", elem_id=ELEM["png"], interactive=False)
          tif = gr.DownloadButton("TIFF (float)", elem_id=ELEM["tif"], interactive=False)
          stl = gr.DownloadButton("STL (relief)", elem_id=ELEM["stl"], interactive=False)
        crop = gr.Image(label="Zoom: input | restored", type="numpy", format="png",
                        elem_id=ELEM["crop"], interactive=False, buttons=["download", "fullscreen"])

    downloads = [exr, png, tif, stl]
    result = [info, status, slider, crop, *downloads, state]
    ready = dict(fn=on_ready, inputs=downloads, outputs=downloads, preprocess=False, queue=False,
                 show_progress="hidden", api_visibility="private")
    restore_inputs = [upload, model, bits, ensemble, azimuth, elevation, exaggeration, state]
    mesh_inputs = [state, z_scale, base, max_error, status]
    for trigger in (upload.upload, run.click):  # the old result (an old error) goes first
      trigger(on_reset, [state], result, preprocess=False, queue=False, show_progress="hidden",
              api_visibility="private").then(
          on_restore, restore_inputs, result, preprocess=False,
          show_progress_on=[status, slider]).then(
          on_files, mesh_inputs, [*downloads, status], preprocess=False).then(**ready)
    upload.clear(on_reset, [state], result, preprocess=False, queue=False,
                 show_progress="hidden", api_visibility="private")
    for control in (azimuth, elevation, exaggeration):
      control.release(on_light, [state, azimuth, elevation, exaggeration], [slider, crop],
                      preprocess=False)
    for control in (z_scale, base, max_error):
      control.submit(on_mesh, mesh_inputs, [stl, status], preprocess=False).then(**ready)
  return demo


def _lit_pair(upload: Upload, restored, azimuth, elevation, exaggeration):
  """uint8 renderings (lit input, lit restoration), the same light."""
  light = dict(azimuth_deg=azimuth, elevation_deg=elevation, exaggeration=exaggeration)
  gray = upload.gray
  return (lit(gray.to_gray(gray.levels), gray.mask, **light), lit(restored, gray.mask, **light))


def _discard(state: Any, root: Path) -> None:
  """Removes the result folder of a session's previous result (only ever under root); None."""
  if state and Path(state["folder"]).parent == root:
    shutil.rmtree(state["folder"], ignore_errors=True)


# ----------------------------------------------------------------------------
# Serving


GRADIO_CACHE_ENV = "GRADIO_TEMP_DIR"  # where Gradio writes uploads and serves files from


class Server(NamedTuple):
  """A started page: its URL, the Blocks, and the app's temporary folder."""

  url: str
  demo: Any
  root: Path
  folder: tempfile.TemporaryDirectory
  previous_cache: str | None  # GRADIO_TEMP_DIR before start

  def close(self) -> None:
    """Stops the server, removes the app's folder (uploads and results), restores the env."""
    with contextlib.suppress(Exception):
      self.demo.close()
    self.folder.cleanup()
    _set_cache(self.previous_cache)


def start(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *,
          max_upload_mb: float = DEFAULT_MAX_UPLOAD_MB, max_pixels: int = DEFAULT_MAX_PIXELS,
          max_triangles: int = MAX_STL_TRIANGLES, warm_up: bool = True) -> Server:
  """Starts the page on host:port in a background thread and returns at once.

  The app's folder (a new temporary folder) is Gradio's cache
  (GRADIO_TEMP_DIR, set for this process), so uploads and results are
  written, and files served, only there. warm_up: load the model and
  compile the network and the shading for a small image first.
  """
  folder = tempfile.TemporaryDirectory(prefix="gdc-app-")
  root = Path(folder.name).resolve()
  previous = os.environ.get(GRADIO_CACHE_ENV)
  _set_cache(str(root))
  os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
  try:
    if warm_up:
      _warm_up()
    demo = build_app(root, max_pixels=max_pixels, max_upload_mb=max_upload_mb,
                     max_triangles=max_triangles)
    demo.queue(default_concurrency_limit=1)  # one restore at a time: it takes every core
    demo.launch(server_name=host, server_port=port, share=False, prevent_thread_lock=True,
                quiet=True, max_file_size=f"{max_upload_mb:g}mb", ssr_mode=False,
                show_error=False, footer_links=[], mcp_server=False, enable_monitoring=False)
  except BaseException:
    folder.cleanup()
    _set_cache(previous)
    raise
  return Server(f"http://{'[' + host + ']' if ':' in host else host}:{port}/", demo, root, folder,
                previous)


def _set_cache(folder: str | None) -> None:
  if folder is None:
    os.environ.pop(GRADIO_CACHE_ENV, None)
  else:
    os.environ[GRADIO_CACHE_ENV] = folder


def _warm_up() -> None:
  """Loads the default model and compiles restore and shade once (a 64² ramp)."""
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)
  ramp = np.tile(np.arange(64, dtype=np.uint8), (64, 1))
  gray, _ = input_policy.levels_input(ramp)
  lit(gray.to_gray(pipeline.restore(gray).levels))


def serve(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, **kwargs) -> None:
  """Runs the page until Ctrl-C or SIGTERM (raised on, after cleaning up), printing its URL.

  See start for kwargs. A first line comes at once: loading Gradio and JAX and the
  warm-up (start) take seconds, and the URL is printed when the page is ready.
  """
  warming = ", warming up the model" if kwargs.get("warm_up", True) else ""
  print(f"gdc app: starting{warming}…", flush=True)
  server = start(host, port, **kwargs)
  print(f"gdc app: serving on {server.url} (Ctrl-C to stop)", flush=True)
  try:
    with errors.sigterm_raises():
      while server.demo.is_running:
        time.sleep(0.2)
  finally:
    server.close()


# ----------------------------------------------------------------------------
# `gdc app` (cli.py adds the subcommand with add_arguments and runs main)


def main(args: argparse.Namespace) -> int:
  """Runs `gdc app` with parsed args (add_arguments) until Ctrl-C (KeyboardInterrupt: exit 130
  under errors.handle, as every `gdc` command); 0 if the server stops by itself."""
  if importlib.util.find_spec("gradio") is None:  # not imported here: serve says it starts first
    raise PageError("gdc app: the web page needs the app extra: pip install 'gdc_jax[app]'")
  if not 0 < args.port < 65536:
    raise PageError(f"gdc app: --port {args.port} is not a port (1..65535)")
  if not args.max_upload_mb > 0 or not args.max_pixels > 0 or not args.max_triangles > 0:
    raise PageError("gdc app: --max-upload-mb, --max-pixels and --max-triangles must be > 0")
  serve(args.host, args.port, max_upload_mb=args.max_upload_mb, max_pixels=args.max_pixels,
        max_triangles=args.max_triangles, warm_up=args.warm_up)
  return 0


if __name__ == "__main__":  # python -m gdc_jax.apps.app [flags]: `gdc app` without the gdc command
  _parser = argparse.ArgumentParser(prog="gdc app", description="A local web page to restore "
                                    "height maps (gdc_jax.apps.app).")
  add_arguments(_parser)
  _args = _parser.parse_args()
  sys.exit(errors.handle(lambda: main(_args), "gdc app"))
