"""File formats, read and written in one place.

Height maps are float32 arrays in gray levels (0..255 for an 8-bit source),
shape [H, W]. Every writer goes through :func:`atomic_output`: the file is
written under a temporary name in the destination folder and renamed into
place, so a crash or a kill never leaves a half-written file under the final
name.

Supported height formats (by extension):
  * ``.exr``  float32, one channel ``Y`` (OpenEXR, ZIP compression)
  * ``.tif``/``.tiff`` float32 (tifffile)
  * ``.npy``  float32 (NumPy)
  * ``.png``  16-bit: value = round(height / 255 * 65535), i.e. gray levels
    scaled by 257, so an 8-bit level g maps exactly to g * 257.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

HEIGHT_EXTENSIONS = (".exr", ".tif", ".tiff", ".npy", ".png")
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".gif")
MESH_EXTENSIONS = (".stl", ".ply", ".obj", ".off")

# 16-bit PNG heights store gray levels scaled by 65535 / 255 = 257.
PNG16_PER_GRAY_LEVEL = 65535.0 / 255.0


class FormatError(ValueError):
  """A file that cannot be read or written as asked (names file and reason)."""


def _ext(path: str | os.PathLike) -> str:
  return Path(path).suffix.lower()


def check_output_path(path: str | os.PathLike, allowed: tuple[str, ...] | None = None) -> Path:
  """Returns `path` as a Path after checking its folder exists and its extension."""
  path = Path(path)
  parent = path.parent if str(path.parent) else Path(".")
  if not parent.is_dir():
    raise FormatError(f"{path}: output folder {parent} does not exist")
  if allowed is not None and _ext(path) not in allowed:
    raise FormatError(
        f"{path}: unsupported output format {_ext(path)!r}; use one of {', '.join(allowed)}")
  return path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
  """Yields a temporary path beside `path`; renames it to `path` on success.

  On any exception the temporary file is removed and `path` is untouched.
  The temporary name keeps the extension so libraries that pick a format by
  suffix (trimesh, Pillow, tifffile) still do the right thing.
  """
  path = check_output_path(path)
  fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}",
                             dir=path.parent if str(path.parent) else ".")
  os.close(fd)
  tmp_path = Path(tmp)
  try:
    yield tmp_path
    # mkstemp creates the file 0600; give the result the usual umask permissions.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    os.replace(tmp_path, path)
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      tmp_path.unlink()
    raise


# ----------------------------------------------------------------------------
# OpenEXR


def write_exr(path: str | os.PathLike, image: np.ndarray, channel: str = "Y") -> None:
  """Writes a float32 [H, W] array (or [H, W, C] with channels R, G, B[, A])."""
  import OpenEXR  # pylint: disable=g-import-not-at-top

  image = np.ascontiguousarray(image, dtype=np.float32)
  if image.ndim == 2:
    channels = {channel: image}
  elif image.ndim == 3 and image.shape[-1] in (3, 4):
    names = "RGBA"[: image.shape[-1]]
    channels = {n: np.ascontiguousarray(image[..., i]) for i, n in enumerate(names)}
  else:
    raise FormatError(f"{path}: cannot write array of shape {image.shape} as EXR")
  header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
  with atomic_output(path) as tmp:
    OpenEXR.File(header, channels).write(str(tmp))


def read_exr(path: str | os.PathLike) -> np.ndarray:
  """Reads an EXR file: [H, W] for one channel, else [H, W, C] (R, G, B[, A])."""
  import OpenEXR  # pylint: disable=g-import-not-at-top

  try:
    with OpenEXR.File(str(path)) as f:
      channels = {k: np.array(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
  except Exception as e:  # OpenEXR raises RuntimeError with its own text.
    raise FormatError(f"{path}: not a readable OpenEXR file ({e})") from e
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
    raise FormatError(f"{path}: cannot write {image.dtype} array of shape {image.shape} as PNG")
  with atomic_output(path) as tmp:
    pil.save(tmp, format="PNG")


def write_tiff(path: str | os.PathLike, image: np.ndarray) -> None:
  """Writes an array (float32 heights, typically) as TIFF."""
  import tifffile  # pylint: disable=g-import-not-at-top

  with atomic_output(path) as tmp:
    tifffile.imwrite(tmp, np.asarray(image))


def read_tiff(path: str | os.PathLike) -> np.ndarray:
  import tifffile  # pylint: disable=g-import-not-at-top

  try:
    return np.asarray(tifffile.imread(path))
  except Exception as e:
    raise FormatError(f"{path}: not a readable TIFF file ({e})") from e


def read_raster(path: str | os.PathLike, max_pixels: int | None = None) -> np.ndarray:
  """Reads a raster image with its native dtype: [H, W] or [H, W, C].

  Args:
    path: PNG, TIFF, BMP or JPEG file (the first frame of a GIF).
    max_pixels: refuse images with more pixels than this (decompression bombs).

  Raises:
    FormatError: unreadable, truncated, zero-size or too large.
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top

  path = Path(path)
  if not path.is_file():
    raise FormatError(f"{path}: no such file")
  if _ext(path) in (".tif", ".tiff"):
    array = read_tiff(path)
    _check_size(path, array.shape[:2], max_pixels)
    return array
  try:
    with Image.open(path) as pil:
      _check_size(path, (pil.height, pil.width), max_pixels)
      pil.load()
      array = _pil_to_array(pil)
  except FormatError:
    raise
  except Exception as e:  # PIL raises many kinds (OSError, SyntaxError, ...).
    raise FormatError(f"{path}: not a readable image ({e})") from e
  return array


def read_gif_frames(path: str | os.PathLike, max_pixels: int | None = None) -> list[np.ndarray]:
  """Reads every frame of a (possibly animated) GIF as arrays [H, W] or [H, W, C]."""
  from PIL import Image, ImageSequence  # pylint: disable=g-import-not-at-top

  path = Path(path)
  if not path.is_file():
    raise FormatError(f"{path}: no such file")
  try:
    with Image.open(path) as pil:
      _check_size(path, (pil.height, pil.width), max_pixels)
      frames = [_pil_to_array(frame.copy()) for frame in ImageSequence.Iterator(pil)]
  except FormatError:
    raise
  except Exception as e:
    raise FormatError(f"{path}: not a readable GIF ({e})") from e
  return frames


def _check_size(path: Path, shape_hw: tuple[int, int], max_pixels: int | None) -> None:
  h, w = int(shape_hw[0]), int(shape_hw[1])
  if h == 0 or w == 0:
    raise FormatError(f"{path}: zero-size image ({w}x{h})")
  if max_pixels is not None and h * w > max_pixels:
    raise FormatError(
        f"{path}: image of {w}x{h} = {h * w} pixels exceeds the limit of {max_pixels} pixels")


def _pil_to_array(pil) -> np.ndarray:
  mode = pil.mode
  if mode == "P":
    pil = pil.convert("RGBA" if "transparency" in pil.info else "RGB")
  elif mode in ("1", "CMYK", "YCbCr", "LAB", "HSV"):
    pil = pil.convert("L" if mode == "1" else "RGB")
  elif mode == "I;16B":
    pil = pil.convert("I;16")
  array = np.asarray(pil)
  if pil.mode == "I":  # 32-bit int container, typically 16-bit data.
    array = array.astype(np.uint16) if array.max(initial=0) < 65536 else array
  if pil.mode in ("I;16", "I;16L"):
    array = array.astype(np.uint16)
  return array


# ----------------------------------------------------------------------------
# Height maps (float32, gray levels)


def read_height(path: str | os.PathLike) -> np.ndarray:
  """Reads a height map as float32 [H, W] by extension (see module docstring).

  A 16-bit PNG is returned in gray levels (value / 257); an 8-bit PNG as is.
  NaN values (no data) are preserved.
  """
  path = Path(path)
  ext = _ext(path)
  if not path.is_file():
    raise FormatError(f"{path}: no such file")
  if ext == ".npy":
    try:
      array = np.load(path, allow_pickle=False)
    except Exception as e:
      raise FormatError(f"{path}: not a readable .npy file ({e})") from e
  elif ext == ".exr":
    array = read_exr(path)
  elif ext in (".tif", ".tiff"):
    array = read_tiff(path)
  elif ext == ".png":
    raw = read_raster(path)
    array = raw.astype(np.float32) / PNG16_PER_GRAY_LEVEL if raw.dtype == np.uint16 else raw
  else:
    raise FormatError(
        f"{path}: unsupported height format {ext!r}; use one of {', '.join(HEIGHT_EXTENSIONS)}")
  array = np.asarray(array)
  if array.ndim == 3 and array.shape[-1] == 1:
    array = array[..., 0]
  if array.ndim != 2:
    raise FormatError(f"{path}: expected a single-channel height map, got shape {array.shape}")
  if array.size == 0:
    raise FormatError(f"{path}: zero-size height map")
  return array.astype(np.float32)


def write_height(path: str | os.PathLike, height_gray: np.ndarray) -> None:
  """Writes a float [H, W] height map in gray levels by extension."""
  path = check_output_path(path, HEIGHT_EXTENSIONS)
  height_gray = np.asarray(height_gray, dtype=np.float32)
  if height_gray.ndim != 2:
    raise FormatError(f"{path}: expected [H, W] heights, got shape {height_gray.shape}")
  ext = _ext(path)
  if ext == ".exr":
    write_exr(path, height_gray)
  elif ext in (".tif", ".tiff"):
    write_tiff(path, height_gray)
  elif ext == ".npy":
    with atomic_output(path) as tmp:
      with open(tmp, "wb") as f:
        np.save(f, height_gray, allow_pickle=False)
  else:  # .png
    scaled = np.clip(np.round(np.nan_to_num(height_gray) * PNG16_PER_GRAY_LEVEL), 0, 65535)
    write_png(path, scaled.astype(np.uint16))


# ----------------------------------------------------------------------------
# JSON and meshes


def write_json(path: str | os.PathLike, obj: Any) -> None:
  with atomic_output(path) as tmp:
    with open(tmp, "w", encoding="utf-8") as f:
      json.dump(obj, f, indent=1, sort_keys=True)
      f.write("\n")


def read_json(path: str | os.PathLike) -> Any:
  try:
    with open(path, encoding="utf-8") as f:
      return json.load(f)
  except FileNotFoundError as e:
    raise FormatError(f"{path}: no such file") from e
  except json.JSONDecodeError as e:
    raise FormatError(f"{path}: invalid JSON ({e})") from e


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray, **trimesh_kwargs) -> None:
  """Writes a triangle mesh (.stl, .ply, .obj, .off) through trimesh."""
  import trimesh  # pylint: disable=g-import-not-at-top

  path = check_output_path(path, MESH_EXTENSIONS)
  mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces),
                         process=False, **trimesh_kwargs)
  with atomic_output(path) as tmp:
    mesh.export(tmp)


def read_mesh(path: str | os.PathLike):
  """Reads a mesh file as one trimesh.Trimesh (scenes are concatenated).

  Raises:
    FormatError: unreadable file, or a mesh with no faces.
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  path = Path(path)
  if not path.is_file():
    raise FormatError(f"{path}: no such file")
  try:
    loaded = trimesh.load(path, force="mesh", process=False)
  except Exception as e:
    raise FormatError(f"{path}: not a readable mesh ({type(e).__name__}: {e})") from e
  if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
    raise FormatError(f"{path}: mesh has no triangles")
  if not np.all(np.isfinite(loaded.vertices)):
    raise FormatError(f"{path}: mesh has non-finite vertex coordinates")
  return loaded


# ----------------------------------------------------------------------------
# Reports: text, CSV tables, matplotlib figures


def write_text(path: str | os.PathLike, text: str) -> None:
  """Writes a UTF-8 text file (Markdown reports)."""
  with atomic_output(path) as tmp:
    with open(tmp, "w", encoding="utf-8") as f:
      f.write(text)


def write_csv(path: str | os.PathLike, rows: list[dict[str, Any]],
              fieldnames: list[str] | None = None) -> None:
  """Writes dict rows as CSV with a header (columns: `fieldnames`, else the first row's keys)."""
  import csv  # pylint: disable=g-import-not-at-top

  if fieldnames is None:
    fieldnames = list(rows[0]) if rows else []
  with atomic_output(path) as tmp:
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
    raise FormatError(f"{path}: no such file") from e


def write_figure(path: str | os.PathLike, figure, dpi: int = 120) -> None:
  """Saves a matplotlib figure (format by extension: .png, .pdf, .svg)."""
  path = check_output_path(path, (".png", ".pdf", ".svg"))
  with atomic_output(path) as tmp:
    figure.savefig(tmp, dpi=dpi, bbox_inches="tight", format=_ext(path)[1:])


# ----------------------------------------------------------------------------
# Header-only size checks and textured meshes (added for the `gdc` command)


def image_size(path: str | os.PathLike) -> tuple[int, int, int]:
  """(height, width, frames) of a raster image from its header, without decoding pixels.

  Lets callers refuse decompression bombs before reading; TIFFs are
  inspected with tifffile (first page, frames = pages), others with Pillow.

  Raises:
    FormatError: missing or unreadable file.
  """
  path = Path(path)
  if not path.is_file():
    raise FormatError(f"{path}: no such file")
  try:
    if _ext(path) in (".tif", ".tiff"):
      import tifffile  # pylint: disable=g-import-not-at-top

      with tifffile.TiffFile(path) as tif:
        page = tif.pages[0]
        return int(page.imagelength), int(page.imagewidth), len(tif.pages)
    from PIL import Image  # pylint: disable=g-import-not-at-top

    with Image.open(path) as pil:
      return int(pil.height), int(pil.width), int(getattr(pil, "n_frames", 1))
  except Exception as e:  # PIL / tifffile raise many kinds.
    raise FormatError(f"{path}: not a readable image ({e})") from e


def write_obj_with_uv(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
                      uv: np.ndarray) -> None:
  """Writes a triangle mesh with per-vertex texture coordinates as Wavefront OBJ (v, vt, f).

  No material file is written (and none is referenced), so the .obj stands alone.
  """
  import trimesh  # pylint: disable=g-import-not-at-top

  path = check_output_path(path, (".obj",))
  mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces),
                         visual=trimesh.visual.TextureVisuals(uv=np.asarray(uv, np.float64)),
                         process=False)
  text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=True,
                                         return_texture=False, write_texture=False)
  text = "\n".join(line for line in text.splitlines()
                   if not line.startswith(("mtllib ", "usemtl "))) + "\n"
  with atomic_output(path) as tmp:
    tmp.write_text(text, encoding="utf-8")


def read_jsonl(path: str | os.PathLike) -> list[Any]:
  """Reads a JSON-lines file (one JSON value per line; blank lines skipped)."""
  try:
    with open(path, encoding="utf-8") as f:
      lines = [line for line in f if line.strip()]
  except FileNotFoundError as e:
    raise FormatError(f"{path}: no such file") from e
  try:
    return [json.loads(line) for line in lines]
  except json.JSONDecodeError as e:
    raise FormatError(f"{path}: invalid JSON line ({e})") from e
