"""File formats, read and written in one place (through gdc_jax.files.atomic).

Height maps are float32 arrays in gray levels (0..255 for an 8-bit source),
shape [H, W].

Supported height formats (by extension):
  * ``.exr``  float32, one channel ``Y`` (OpenEXR, ZIP compression)
  * ``.tif``/``.tiff`` float32 (tifffile)
  * ``.npy``  float32 (NumPy)
  * ``.png``  16-bit: value = round(height / 255 * 65535), i.e. gray levels
    scaled by 257, so an 8-bit level g maps exactly to g * 257.

Units of float heights (:func:`write_height`, ``units=``): ``"levels"``
writes gray levels (0..255 for an 8-bit source); ``"fraction"`` writes
height / 255 (quantize.MAX_LEVEL_8BIT), i.e. 0..1 of the source's full scale (8-bit g/255;
16-bit v/65535 = (v/257)/255), the way Blender, Godot and Unity read 8- and
16-bit PNGs. EXR and TIFF record the choice (EXR header attributes
``gdc_units`` and ``gdc_full_scale``; TIFF: the same keys in the JSON
ImageDescription) and :func:`read_height` turns recorded fractions back into
gray levels. A .npy file cannot record it: its reader must be told
(``read_height(path, units="fraction")``); files without a record are read
as gray levels. 16-bit PNG is always gray·257 (0..65535 = 0..1 of full
scale in those tools).

Also (pictures are decoded by gdc_jax.files.pictures):
JSON, JSONL, CSV and text, meshes (trimesh) and figures (matplotlib).
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
import shutil
from typing import Any, NamedTuple

import numpy as np

from gdc_jax.core import quantize
from gdc_jax.files import atomic
from gdc_jax.files import pictures

HEIGHT_EXTENSIONS = (".exr", ".tif", ".tiff", ".npy", ".png")
# Units of float height files (module docstring), recorded under these keys in EXR and TIFF.
HEIGHT_UNITS = ("fraction", "levels")
UNITS_KEY, FULL_SCALE_KEY = "gdc_units", "gdc_full_scale"
MESH_EXTENSIONS = (".stl", ".ply", ".obj", ".off")

# 8-bit data in 16 bits: v = g·257 = g·65535/255, so level 255 is 65535 (16-bit PNG heights).
LEVELS_PER_16BIT = 257


# ----------------------------------------------------------------------------
# OpenEXR


def write_exr(path: str | os.PathLike, image: np.ndarray, channel: str = "Y",
              attributes: dict[str, str | float] | None = None) -> None:
  """Writes a float32 [H, W] array (or [H, W, C] with channels R, G, B[, A]).

  attributes: extra header attributes (strings or floats), e.g. the units.
  """
  import OpenEXR  # pylint: disable=g-import-not-at-top

  image = np.ascontiguousarray(image, dtype=np.float32)
  if image.ndim == 2:
    channels = {channel: image}
  elif image.ndim == 3 and image.shape[-1] in (3, 4):
    names = "RGBA"[: image.shape[-1]]
    channels = {n: np.ascontiguousarray(image[..., i]) for i, n in enumerate(names)}
  else:
    raise atomic.FormatError(f"{path}: cannot write array of shape {image.shape} as EXR")
  header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
            **(attributes or {})}
  with atomic.atomic_output(path) as tmp:
    try:
      OpenEXR.File(header, channels).write(str(tmp))
    except RuntimeError as e:  # OpenEXR's own text names the temporary, not `path`
      raise _write_error(path, e, image.nbytes) from e


def _write_error(path: str | os.PathLike, error: Exception, nbytes: int) -> OSError:
  """An OSError naming the file a library failed to write: ENOSPC when its disk is full."""
  free = shutil.disk_usage(Path(path).absolute().parent).free
  if free < nbytes:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
  return OSError(errno.EIO, f"could not write ({error})", str(path))


def read_exr(path: str | os.PathLike) -> np.ndarray:
  """Reads an EXR file: [H, W] for one channel, else [H, W, C] (R, G, B[, A])."""
  import OpenEXR  # pylint: disable=g-import-not-at-top

  try:
    with OpenEXR.File(str(path)) as f:
      channels = {k: np.array(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
  except Exception as e:  # OpenEXR raises RuntimeError with its own text.
    raise atomic.FormatError(f"{path}: not a readable OpenEXR file ({e})") from e
  if len(channels) == 1:
    (only,) = channels.values()
    return only if only.ndim == 2 else only[..., 0] if only.shape[-1] == 1 else only
  ordered = [channels[k] for k in "RGBA" if k in channels]
  if not ordered:
    ordered = [channels[k] for k in sorted(channels)]
  if len(ordered) == 1 and ordered[0].ndim == 3:
    return ordered[0]
  return np.stack(ordered, axis=-1)


# ----------------------------------------------------------------------------
# Raster images (PNG, TIFF, BMP, JPEG, GIF)


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
  """Writes a uint8 (L, RGB, RGBA) or uint16 (grayscale) array as PNG."""
  from PIL import Image  # pylint: disable=g-import-not-at-top

  image = np.asarray(image)
  if image.dtype == np.uint16 and image.ndim == 2:
    pil = Image.fromarray(image)  # mode I;16
  elif image.dtype == np.uint8 and image.ndim in (2, 3):
    pil = Image.fromarray(image)
  else:
    raise atomic.FormatError(f"{path}: cannot write {image.dtype} array of shape {image.shape} as PNG")
  with atomic.atomic_output(path) as tmp:
    pil.save(tmp, format="PNG")


def write_tiff(path: str | os.PathLike, image: np.ndarray,
               metadata: dict[str, str | float] | None = None) -> None:
  """Writes an array (float32 heights, typically) as TIFF.

  metadata: keys stored in the JSON ImageDescription (tifffile's shaped
  format, beside "shape"), e.g. the units.
  """
  import tifffile  # pylint: disable=g-import-not-at-top

  with atomic.atomic_output(path) as tmp:
    tifffile.imwrite(tmp, np.asarray(image), metadata=dict(metadata or {}))


# ----------------------------------------------------------------------------
# Height maps (float32, gray levels)


class HeightRecord(NamedTuple):
  """The units a height file records: 'fraction' or 'levels', and gray levels at 1.0."""

  units: str
  full_scale: float


def height_record(path: str | os.PathLike) -> HeightRecord | None:
  """The units recorded in an EXR or TIFF height file (module docstring), or None.

  Reads the header only. None for other formats and for files written
  without a record (older gdc_jax, other tools).

  Raises:
    FormatError: an unreadable file, or a record with an unknown unit or scale.
  """
  path = atomic.check_input_file(path)
  ext = atomic._ext(path)
  try:
    if ext == ".exr":
      import OpenEXR  # pylint: disable=g-import-not-at-top

      with OpenEXR.File(str(path), header_only=True) as f:
        fields = dict(f.header())  # the File clears its header when closed
    elif ext in (".tif", ".tiff"):
      import tifffile  # pylint: disable=g-import-not-at-top

      with tifffile.TiffFile(path) as tif:
        fields = (tif.shaped_metadata or ({},))[0] or {}
    else:
      return None
  except Exception as e:  # OpenEXR / tifffile raise many kinds
    raise atomic.FormatError(f"{path}: not a readable {ext[1:].upper()} file ({e})") from e
  if UNITS_KEY not in fields:
    return None
  units, full_scale = fields[UNITS_KEY], fields.get(FULL_SCALE_KEY, quantize.MAX_LEVEL_8BIT)
  if units not in HEIGHT_UNITS:
    raise atomic.FormatError(f"{path}: unknown {UNITS_KEY} {units!r}; expected one of "
                      f"{', '.join(HEIGHT_UNITS)}")
  if not (isinstance(full_scale, (int, float)) and np.isfinite(full_scale) and full_scale > 0):
    raise atomic.FormatError(f"{path}: {FULL_SCALE_KEY} must be a positive number, got {full_scale!r}")
  return HeightRecord(str(units), float(full_scale))


def _check_units(units: str | None) -> None:
  if units is not None and units not in HEIGHT_UNITS:
    raise ValueError(f"units must be one of {', '.join(HEIGHT_UNITS)}, got {units!r}")


def read_height(path: str | os.PathLike, *, units: str | None = None) -> np.ndarray:
  """Reads a height map as float32 [H, W] in gray levels, by extension (module docstring).

  A 16-bit PNG is returned in gray levels (value / 257); an 8-bit PNG as is.
  EXR and TIFF files that record fraction units are multiplied by their
  recorded full scale. NaN values (no data) are preserved; complex (or other
  non-real) values and finite ones beyond float32 are a FormatError naming the file.

  Args:
    units: what a file without a record holds (.npy, other tools' EXR or
      TIFF): 'levels' (None: the default) or 'fraction'. A recorded unit
      that differs from an explicit `units` is an error. PNGs ignore it.
  """
  _check_units(units)
  path = Path(path)
  ext = atomic._ext(path)
  atomic.check_input_file(path)
  record = height_record(path) if ext in (".exr", ".tif", ".tiff") else None
  if record is not None and units is not None and record.units != units:
    raise atomic.FormatError(f"{path}: file records {UNITS_KEY} {record.units!r}, not the {units!r} "
                      "asked for")
  if record is None:
    record = HeightRecord(units or "levels", quantize.MAX_LEVEL_8BIT)
  if ext == ".npy":
    try:
      array = np.load(path, allow_pickle=False)
    except Exception as e:
      raise atomic.FormatError(f"{path}: not a readable .npy file ({e})") from e
  elif ext == ".exr":
    array = read_exr(path)
  elif ext in (".tif", ".tiff"):
    array = pictures.read_tiff(path)
  elif ext == ".png":
    raw = pictures.read_raster(path)
    array = raw.astype(np.float32) / LEVELS_PER_16BIT if raw.dtype == np.uint16 else raw
  else:
    raise atomic.FormatError(
        f"{path}: unsupported height format {ext!r}; use one of {', '.join(HEIGHT_EXTENSIONS)}")
  array = np.asarray(array)
  if array.ndim == 3 and array.shape[-1] == 1:
    array = array[..., 0]
  if array.ndim != 2:
    raise atomic.FormatError(f"{path}: expected a single-channel height map, got shape {array.shape}")
  if array.size == 0:
    raise atomic.FormatError(f"{path}: zero-size height map")
  if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
          or array.dtype == bool):
    raise atomic.FormatError(f"{path}: holds {array.dtype} values, not real heights"
                             + ("; keep the real part (np.real) if that is the height"
                                if np.iscomplexobj(array) else ""))
  if ext != ".png" and record.units == "fraction":
    return _float32_heights(path, array.astype(np.float64) * record.full_scale)
  if array.dtype.kind == "f" and array.dtype.itemsize > 4:  # whole numbers all fit float32
    return _float32_heights(path, array)
  return array.astype(np.float32)


def _float32_heights(path: Path, heights: np.ndarray) -> np.ndarray:
  """Float heights as float32; refuses finite values beyond float32 (they would turn to inf)."""
  with np.errstate(invalid="ignore"):  # NaN (no data) compares False
    beyond = np.abs(heights) > np.finfo(np.float32).max
  beyond &= np.isfinite(heights)
  if beyond.any():
    raise atomic.FormatError(f"{path}: {int(beyond.sum())} heights (up to "
                             f"{float(np.max(np.abs(heights[beyond]))):g} levels) lie beyond "
                             "float32's range")
  return heights.astype(np.float32)


def write_height(path: str | os.PathLike, height_gray: np.ndarray, *,
                 units: str = "levels") -> None:
  """Writes a float [H, W] height map given in gray levels, by extension.

  Args:
    units: how EXR, TIFF and .npy store it (module docstring): 'levels'
      (gray levels, the library's unit) or 'fraction' (height_gray / 255,
      0..1 of full scale, as height-map tools read PNGs). EXR and TIFF
      record it; 16-bit PNG is gray·257 either way.
  """
  _check_units(units)
  path = atomic.check_output_path(path, HEIGHT_EXTENSIONS)
  height_gray = np.asarray(height_gray, dtype=np.float32)
  if height_gray.ndim != 2:
    raise atomic.FormatError(f"{path}: expected [H, W] heights, got shape {height_gray.shape}")
  ext = atomic._ext(path)
  stored = height_gray
  if units == "fraction" and ext != ".png":
    stored = (height_gray.astype(np.float64) / quantize.MAX_LEVEL_8BIT).astype(np.float32)
  record = {UNITS_KEY: units, FULL_SCALE_KEY: quantize.MAX_LEVEL_8BIT}
  if ext == ".exr":
    write_exr(path, stored, attributes=record)
  elif ext in (".tif", ".tiff"):
    write_tiff(path, stored, metadata=record)
  elif ext == ".npy":
    with atomic.atomic_output(path) as tmp:
      with open(tmp, "wb") as f:
        np.save(f, stored, allow_pickle=False)
  else:  # .png
    scaled = np.clip(np.round(np.nan_to_num(height_gray) * LEVELS_PER_16BIT), 0, 65535)
    write_png(path, scaled.astype(np.uint16))


# ----------------------------------------------------------------------------
# JSON and meshes


def _nonfinite_at(obj: Any, where: str = "") -> tuple[str, float] | None:
  """(key path, value) of the first NaN or ±inf float in `obj`'s dicts and lists, or None."""
  if isinstance(obj, float):
    return None if np.isfinite(obj) else (where or "the top level", obj)
  if isinstance(obj, dict):
    items = ((f"{where}.{k}" if where else str(k), v) for k, v in obj.items())
  elif isinstance(obj, (list, tuple)):
    items = ((f"{where}[{i}]", v) for i, v in enumerate(obj))
  else:
    return None
  for key, value in items:
    found = _nonfinite_at(value, key)
    if found is not None:
      return found
  return None


def json_text(obj: Any, path: str | os.PathLike, indent: int | None = None) -> str:
  """`obj` as strict JSON text (keys sorted), for the file `path`.

  JSON has no NaN or Infinity (Python's default writes them anyway, and
  strict readers refuse the file): a value that may be missing must be
  None (null) before it gets here; any other non-finite number is a bug.

  Raises:
    ValueError: a NaN or ±inf in `obj`, naming `path` and its key.
  """
  try:
    return json.dumps(obj, indent=indent, sort_keys=True, allow_nan=False)
  except ValueError as e:
    found = _nonfinite_at(obj)
    if found is None:
      raise
    raise ValueError(f"{path}: non-finite number {found[1]} at key {found[0]!r}; JSON has no "
                     "NaN or Infinity (write None where a value is missing)") from e


def write_json(path: str | os.PathLike, obj: Any) -> None:
  """Writes `obj` as indented strict JSON (:func:`json_text`), atomically."""
  text = json_text(obj, path, indent=1) + "\n"  # before the file is opened: no partial file
  with atomic.atomic_output(path) as tmp:
    with open(tmp, "w", encoding="utf-8") as f:
      f.write(text)


def read_json(path: str | os.PathLike) -> Any:
  """The JSON value in `path`; a missing or malformed file is a FormatError naming it."""
  try:
    with open(path, encoding="utf-8") as f:
      return json.load(f)
  except FileNotFoundError as e:
    raise atomic.FormatError(f"{path}: no such file") from e
  except json.JSONDecodeError as e:
    raise atomic.FormatError(f"{path}: invalid JSON ({e})") from e


def _check_float32_coordinates(path: Path, name: str, values: np.ndarray) -> None:
  """Refuses mesh coordinates (vertices, UVs) that are NaN or Inf in float32, naming the file."""
  values = np.asarray(values, np.float64)
  with np.errstate(invalid="ignore"):  # NaN compares False
    bad = ~(np.abs(values) <= np.finfo(np.float32).max)
  if bad.any():
    raise atomic.FormatError(f"{path}: {int(bad.sum())} {name} coordinates are NaN, Inf or "
                             "beyond float32, in which meshes are written; nothing written")


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray, **trimesh_kwargs) -> None:
  """Writes a triangle mesh (.stl, .ply, .obj, .off) through trimesh.

  Raises:
    FormatError: a vertex coordinate that float32 (STL's, and the readers' of PLY and OBJ)
      cannot hold: NaN, Inf or beyond its range.
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  path = atomic.check_output_path(path, MESH_EXTENSIONS)
  _check_float32_coordinates(path, "vertex", vertices)
  mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces),
                         process=False, **trimesh_kwargs)
  with atomic.atomic_output(path) as tmp:
    mesh.export(tmp)


def read_mesh(path: str | os.PathLike):
  """Reads a mesh file as one trimesh.Trimesh (scenes are concatenated).

  Raises:
    FormatError: unreadable file, or a mesh with no faces.
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  path = Path(path)
  atomic.check_input_file(path)
  try:
    loaded = trimesh.load(path, force="mesh", process=False)
  except Exception as e:
    raise atomic.FormatError(f"{path}: not a readable mesh ({type(e).__name__}: {e})") from e
  if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
    raise atomic.FormatError(f"{path}: mesh has no triangles")
  if not np.all(np.isfinite(loaded.vertices)):
    raise atomic.FormatError(f"{path}: mesh has non-finite vertex coordinates")
  return loaded


# ----------------------------------------------------------------------------
# Reports: text, CSV tables, matplotlib figures


def write_text(path: str | os.PathLike, text: str) -> None:
  """Writes a UTF-8 text file (Markdown reports)."""
  with atomic.atomic_output(path) as tmp:
    with open(tmp, "w", encoding="utf-8") as f:
      f.write(text)


def write_csv(path: str | os.PathLike, rows: list[dict[str, Any]],
              fieldnames: list[str] | None = None) -> None:
  """Writes dict rows as CSV with a header (columns: `fieldnames`, else the first row's keys)."""
  import csv  # pylint: disable=g-import-not-at-top

  if fieldnames is None:
    fieldnames = list(rows[0]) if rows else []
  with atomic.atomic_output(path) as tmp:
    with open(tmp, "w", encoding="utf-8", newline="") as f:
      writer = csv.DictWriter(f, fieldnames=fieldnames, extrasaction="ignore")
      writer.writeheader()
      writer.writerows(rows)


def read_csv(path: str | os.PathLike) -> list[dict[str, str]]:
  """Reads a CSV file with a header as a list of dict rows (values as strings)."""
  import csv  # pylint: disable=g-import-not-at-top

  try:
    with open(path, encoding="utf-8", newline="") as f:
      return list(csv.DictReader(f))
  except FileNotFoundError as e:
    raise atomic.FormatError(f"{path}: no such file") from e


def write_figure(path: str | os.PathLike, figure, dpi: int = 120) -> None:
  """Saves a matplotlib figure (format by extension: .png, .pdf, .svg)."""
  path = atomic.check_output_path(path, (".png", ".pdf", ".svg"))
  with atomic.atomic_output(path) as tmp:
    figure.savefig(tmp, dpi=dpi, bbox_inches="tight", format=atomic._ext(path)[1:])


# ----------------------------------------------------------------------------
# Image headers (sizes before decoding) and textured meshes


def height_shape(path: str | os.PathLike) -> tuple[int, ...]:
  """The shape of the array read_height decodes from a height file, from its header alone.

  [H, W] for one channel, else [H, W, C] (EXR), or the file's own shape (a
  .npy, the first series of a TIFF: [N, H, W] for a stack), so callers can
  refuse a size before decoding (a ZIP-compressed EXR of zeros is tiny on
  disk). A PNG gives [H, W] (pictures.image_header; read_height takes its first frame).

  Raises:
    FormatError: a missing, unreadable or unsupported file.
  """
  path = atomic.check_input_file(path)
  ext = atomic._ext(path)
  if ext not in HEIGHT_EXTENSIONS:
    raise atomic.FormatError(
        f"{path}: unsupported height format {ext!r}; use one of {', '.join(HEIGHT_EXTENSIONS)}")
  if ext == ".png":
    header = pictures.image_header(path)
    return (header.height, header.width)
  try:
    if ext == ".exr":
      import OpenEXR  # pylint: disable=g-import-not-at-top

      with OpenEXR.File(str(path), header_only=True) as f:
        fields = dict(f.header())  # the File clears its header when closed
      (x0, y0), (x1, y1) = (np.asarray(corner, np.int64) for corner in fields["dataWindow"])
      rows, cols = max(int(y1 - y0 + 1), 0), max(int(x1 - x0 + 1), 0)
      channels = len(fields["channels"])
      return (rows, cols) if channels == 1 else (rows, cols, channels)
    if ext == ".npy":
      with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        if version not in ((1, 0), (2, 0), (3, 0)):
          raise ValueError(f"unknown .npy format version {version}")
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)  # 3.0: 2.0's, UTF-8 names
        shape, _, _ = read_header(f)
      return tuple(int(n) for n in shape)
    import tifffile  # pylint: disable=g-import-not-at-top

    with tifffile.TiffFile(path) as tif:
      if not tif.series:
        raise atomic.FormatError(f"{path}: TIFF file has no image")
      return tuple(int(n) for n in tif.series[0].shape)  # what tifffile.imread decodes
  except atomic.FormatError:
    raise
  except Exception as e:  # OpenEXR, numpy and tifffile raise many kinds
    kind = ".npy" if ext == ".npy" else ext[1:].upper()
    raise atomic.FormatError(f"{path}: not a readable {kind} file ({e})") from e


def write_obj_with_uv(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
                      uv: np.ndarray) -> None:
  """Writes a triangle mesh with per-vertex texture coordinates as Wavefront OBJ (v, vt, f).

  No material file is written (and none is referenced), so the .obj stands alone.
  Coordinates are checked as write_mesh checks them (UVs too).
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  path = atomic.check_output_path(path, (".obj",))
  _check_float32_coordinates(path, "vertex", vertices)
  _check_float32_coordinates(path, "UV", uv)
  mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces),
                         visual=trimesh.visual.TextureVisuals(uv=np.asarray(uv, np.float64)),
                         process=False)
  text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=True,
                                         return_texture=False, write_texture=False)
  text = "\n".join(line for line in text.splitlines()
                   if not line.startswith(("mtllib ", "usemtl "))) + "\n"
  with atomic.atomic_output(path) as tmp:
    tmp.write_text(text, encoding="utf-8")


def read_jsonl(path: str | os.PathLike) -> list[Any]:
  """Reads a JSON-lines file (one JSON value per line; blank lines skipped)."""
  try:
    with open(path, encoding="utf-8") as f:
      lines = [line for line in f if line.strip()]
  except FileNotFoundError as e:
    raise atomic.FormatError(f"{path}: no such file") from e
  try:
    return [json.loads(line) for line in lines]
  except json.JSONDecodeError as e:
    raise atomic.FormatError(f"{path}: invalid JSON line ({e})") from e
