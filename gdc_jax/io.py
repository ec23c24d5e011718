"""File formats, read and written in one place.

Height maps are float32 arrays in gray levels (0..255 for an 8-bit source),
shape [H, W]. Every writer goes through :func:`atomic_output`: the file is
written under a temporary name in the destination folder and renamed into
place, so a crash or a kill never leaves a half-written file under the final
name. Several outputs of one run are committed together by
:func:`atomic_outputs` (all renamed, or none), a folder by
:func:`atomic_directory`; :func:`remove_stale_temporaries` clears what a
killed writer left.

The input policy of restoring a picture (bit depth, JPEG, alpha, RGB, size
limits, multi-frame files) is :func:`read_gray_input`, built from
:func:`read_input_frames` and :func:`interpret_image`.

Supported height formats (by extension):
  * ``.exr``  float32, one channel ``Y`` (OpenEXR, ZIP compression)
  * ``.tif``/``.tiff`` float32 (tifffile)
  * ``.npy``  float32 (NumPy)
  * ``.png``  16-bit: value = round(height / 255 * 65535), i.e. gray levels
    scaled by 257, so an 8-bit level g maps exactly to g * 257.

Units of float heights (:func:`write_height`, ``units=``): ``"levels"``
writes gray levels (0..255 for an 8-bit source); ``"fraction"`` writes
height / FULL_SCALE_GRAY, i.e. 0..1 of the source's full scale (8-bit g/255;
16-bit v/65535 = (v/257)/255), the way Blender, Godot and Unity read 8- and
16-bit PNGs. EXR and TIFF record the choice (EXR header attributes
``gdc_units`` and ``gdc_full_scale``; TIFF: the same keys in the JSON
ImageDescription) and :func:`read_height` turns recorded fractions back into
gray levels. A .npy file cannot record it: its reader must be told
(``read_height(path, units="fraction")``); files without a record are read
as gray levels. 16-bit PNG is always gray·257 (0..65535 = 0..1 of full
scale in those tools).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import secrets
import shutil
import tempfile
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import numpy as np

HEIGHT_EXTENSIONS = (".exr", ".tif", ".tiff", ".npy", ".png")
# Units of float height files (module docstring), recorded under these keys in EXR and TIFF.
HEIGHT_UNITS = ("fraction", "levels")
UNITS_KEY, FULL_SCALE_KEY = "gdc_units", "gdc_full_scale"
FULL_SCALE_GRAY = 255.0  # gray levels at fraction 1.0 (8-bit 255; 16-bit 65535 = 255·257)
MESH_EXTENSIONS = (".stl", ".ply", ".obj", ".off")

# 8-bit data in 16 bits: v = g·257 = g·65535/255, so level 255 is 65535 (16-bit PNG heights).
LEVELS_PER_16BIT = 257


class FormatError(ValueError):
  """A file that cannot be read or written as asked (names file and reason)."""


def _ext(path: str | os.PathLike) -> str:
  return Path(path).suffix.lower()


def check_input_file(path: str | os.PathLike) -> Path:
  """Returns `path` as a Path after checking it is an existing regular file (says what it is)."""
  path = Path(path)
  if path.is_dir():
    raise FormatError(f"{path}: is a directory, not a file")
  if not path.exists():
    raise FormatError(f"{path}: no such file")
  if not path.is_file():
    raise FormatError(f"{path}: not a regular file")
  return path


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


# Temporaries of atomic_outputs that are being written (temporary -> final path).
_TEMPORARIES: dict[Path, Path] = {}
STALE_TEMPORARY_AGE_S = 600.0  # a leftover older than this is a killed writer's, not a live one's


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
  """Yields a temporary path beside `path`; renames it to `path` on success.

  On any exception the temporary file is removed and `path` is untouched.
  The temporary name keeps the extension so libraries that pick a format by
  suffix (trimesh, Pillow, tifffile) still do the right thing. A `path` that
  is itself a temporary of :func:`atomic_outputs` is written in place (that
  set commits it).
  """
  path = Path(path)
  final = _TEMPORARIES.get(path.absolute())
  if final is None:
    with atomic_outputs([path]) as (tmp,):
      yield tmp
    return
  try:
    yield path
  except OSError as e:
    raise _naming(e, final if e.filename in (None, str(path)) else None) from e


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
  """Yields a temporary path beside each of `paths`; renames them all into place as a set.

  The temporaries are created first (so an unwritable folder, a name too
  long or a path that is a directory fails before any work). Nothing is
  renamed unless the block finished; while renaming, each replaced file is
  kept (a hard link) until all renames are done, and on a failure the renames
  done so far are undone. So on any exception every temporary is removed and
  every path is exactly as it was. An OSError names the final path, not the
  temporary. Temporaries are named .<stem>.XXXXXXXX.tmp<suffix> (see
  remove_stale_temporaries).
  """
  finals = [check_output_path(p) for p in paths]
  for final in finals:
    if final.is_dir():
      raise FormatError(f"{final}: is a directory, not a file to write")
  temps: list[Path] = []
  try:
    for final in finals:
      try:
        fd, tmp = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=f".tmp{final.suffix}",
                                   dir=final.parent if str(final.parent) else ".")
      except OSError as e:
        raise _naming(e, final) from e
      os.close(fd)
      temps.append(Path(tmp))
      _TEMPORARIES[temps[-1].absolute()] = final
    try:
      yield list(temps)
    except OSError as e:
      named = _TEMPORARIES.get(Path(e.filename).absolute()) if isinstance(e.filename, str) else None
      raise _naming(e, named or (finals[0] if len(finals) == 1 and not e.filename else None)) from e
    for tmp in temps:
      os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the usual permissions
    _rename_all(temps, finals)
  finally:
    for tmp in temps:
      _TEMPORARIES.pop(tmp.absolute(), None)
      with contextlib.suppress(FileNotFoundError):
        tmp.unlink()


def _rename_all(temps: list[Path], finals: list[Path]) -> None:
  """os.replace of each temporary onto its final path; all of them, or (undone) none."""
  done: list[tuple[Path, Path | None, bool]] = []  # (final, backup, backup is a link)
  try:
    for k, (tmp, final) in enumerate(zip(temps, finals)):
      backup, linked = (None, False)
      if k < len(finals) - 1 and final.exists():  # the last rename has nothing after it to fail
        backup, linked = _back_up(final)
      try:
        os.replace(tmp, final)
      except BaseException:
        if linked:
          backup.unlink()  # `final` is unchanged
        elif backup is not None:
          os.replace(backup, final)
        raise
      done.append((final, backup, linked))
  except BaseException:
    for final, backup, _ in reversed(done):
      if backup is None:
        with contextlib.suppress(FileNotFoundError):
          final.unlink()  # it did not exist before
      else:
        os.replace(backup, final)
    raise
  for _, backup, _ in done:
    if backup is not None:
      with contextlib.suppress(FileNotFoundError):
        backup.unlink()


def _back_up(path: Path) -> tuple[Path, bool]:
  """Keeps `path` under a hidden name beside it: a hard link, else (no links here) renamed."""
  while True:
    backup = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.old{path.suffix}")
    try:
      os.link(path, backup)
      return backup, True
    except FileExistsError:
      continue
    except OSError:
      os.replace(path, backup)
      return backup, False


def _naming(error: OSError, final: Path | None) -> OSError:
  """`error` as an OSError about `final` (the file the user asked for, not a temporary)."""
  if final is None or error.errno is None:
    return error
  return OSError(error.errno, error.strerror or os.strerror(error.errno), str(final))


def remove_stale_temporaries(path: str | os.PathLike,
                             older_than_s: float = STALE_TEMPORARY_AGE_S) -> list[Path]:
  """Removes what killed writers of `path` left beside it; returns what was removed.

  Only hidden entries named as this module names them for `path` go:
  files .<stem>.XXXXXXXX.tmp<suffix> and .old<suffix> (atomic_output(s)),
  folders .<name>.XXXXXXXX.tmp and .old (atomic_directory), and only those
  untouched for `older_than_s` seconds, so a concurrent writer's are safe.
  """
  path = Path(path).absolute()
  return _remove_stale(path.parent, (
      rf"\.{re.escape(path.stem)}\.[a-z0-9_]{{8}}\.(tmp|old){re.escape(path.suffix)}",
      rf"\.{re.escape(path.name)}\.[a-z0-9_]{{8}}\.(tmp|old)"), older_than_s)


def _remove_stale(folder: Path, patterns: Sequence[str], older_than_s: float) -> list[Path]:
  """Removes the entries of `folder` whose names fully match one of `patterns` (regexes)
  and that are untouched for `older_than_s` seconds; returns them."""
  compiled = [re.compile(p) for p in patterns]
  removed = []
  try:
    entries = list(os.scandir(folder))
  except OSError:
    return removed
  for entry in entries:
    if not any(p.fullmatch(entry.name) for p in compiled):
      continue
    try:
      if time.time() - entry.stat(follow_symlinks=False).st_mtime < older_than_s:
        continue
      if entry.is_dir(follow_symlinks=False):
        shutil.rmtree(entry.path)
      else:
        os.unlink(entry.path)
      removed.append(Path(entry.path))
    except OSError:
      continue  # gone already, or not ours to remove
  return removed


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, merge: bool = False) -> Iterator[Path]:
  """Yields an empty staging folder beside `path`; puts it in place on success.

  merge=False: the staging folder replaces `path` as a whole (an existing
  `path` is moved aside first and removed only after the swap succeeded; if
  the swap fails it is moved back, so `path` is the old folder or the new
  one, never a mix and never missing).
  merge=True: the entries of the staging folder are renamed into `path`
  (created if missing), its files as one set (see atomic_outputs: all or,
  undone, none); entries of `path` that the staging folder lacks stay.
  On any exception the staging folder is removed and `path` is untouched.
  """
  path = Path(path).absolute()
  if not path.parent.is_dir():
    raise FormatError(f"{path}: output folder {path.parent} does not exist")
  if path.exists() and not path.is_dir():
    raise FormatError(f"{path}: a folder is to be written here, but this is a file")
  staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
  aside = staging.with_suffix(".old")  # unique per call, like the staging name
  try:
    yield staging
    os.chmod(staging, 0o777 & ~_umask())  # mkdtemp creates 0700
    if not path.exists():
      os.replace(staging, path)
    elif merge:
      children = sorted(staging.iterdir())
      folders = [c for c in children if (path / c.name).is_dir() and not (path / c.name).is_symlink()]
      for child in folders:
        _swap_directory(child, path / child.name, aside)
      files = [c for c in children if c not in folders]
      _rename_all(files, [path / c.name for c in files])
    else:
      _swap_directory(staging, path, aside)
  finally:
    shutil.rmtree(staging, ignore_errors=True)


def _swap_directory(new: Path, target: Path, aside: Path) -> None:
  """Renames the folder `new` to the existing folder `target`, via `aside` (then removed)."""
  os.replace(target, aside)
  try:
    os.replace(new, target)
  except BaseException:
    os.replace(aside, target)
    raise
  shutil.rmtree(aside, ignore_errors=True)


def _umask() -> int:
  umask = os.umask(0)
  os.umask(umask)
  return umask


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
    raise FormatError(f"{path}: cannot write array of shape {image.shape} as EXR")
  header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
            **(attributes or {})}
  with atomic_output(path) as tmp:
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


def write_tiff(path: str | os.PathLike, image: np.ndarray,
               metadata: dict[str, str | float] | None = None) -> None:
  """Writes an array (float32 heights, typically) as TIFF.

  metadata: keys stored in the JSON ImageDescription (tifffile's shaped
  format, beside "shape"), e.g. the units.
  """
  import tifffile  # pylint: disable=g-import-not-at-top

  with atomic_output(path) as tmp:
    tifffile.imwrite(tmp, np.asarray(image), metadata=dict(metadata or {}))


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
  check_input_file(path)
  if _ext(path) in (".tif", ".tiff"):
    array = read_tiff(path)
    _check_size(path, array.shape[:2], max_pixels)
    return array
  try:
    with _pillow_limit_replaced(max_pixels is not None), Image.open(path) as pil:
      _check_size(path, (pil.height, pil.width), max_pixels)
      pil.load()
      array = _pil_to_array(pil)
  except FormatError:
    raise
  except Exception as e:  # PIL raises many kinds (OSError, SyntaxError, ...).
    raise FormatError(f"{path}: not a readable image ({e})") from e
  return array


def read_frames(path: str | os.PathLike, max_pixels: int | None = None) -> list[np.ndarray]:
  """Every frame of a raster image as arrays [H, W] or [H, W, C] (one for a still image).

  Animated GIF and APNG frames come composed as shown; a TIFF gives each of
  its pages (and planes of a stack), samples last: a planar RGB TIFF [3, H, W]
  is one [H, W, 3] frame.
  """
  from PIL import Image, ImageSequence  # pylint: disable=g-import-not-at-top

  path = check_input_file(path)
  if _ext(path) in (".tif", ".tiff"):
    frames = _read_tiff_frames(path)
    for frame in frames:
      _check_size(path, frame.shape[:2], max_pixels)
    return frames
  frames = []
  try:
    with _pillow_limit_replaced(max_pixels is not None), Image.open(path) as pil:
      for frame in ImageSequence.Iterator(pil):  # a GIF frame may grow the canvas
        _check_size(path, (frame.height, frame.width), max_pixels)
        array = _pil_to_array(frame.copy())
        if pil.format == "GIF":  # Pillow gives GIF frames after the first as RGB(A)
          array = _gray_if_channels_equal(array)
        frames.append(array)
  except FormatError:
    raise
  except Exception as e:  # PIL raises many kinds (OSError, SyntaxError, EOFError, ...).
    raise FormatError(f"{path}: not a readable image ({e})") from e
  return frames


def _read_tiff_frames(path: Path) -> list[np.ndarray]:
  import tifffile  # pylint: disable=g-import-not-at-top

  try:
    with tifffile.TiffFile(path) as tif:
      return [frame for series in tif.series
              for frame in _tiff_frames(path, series.axes, series.asarray())]
  except FormatError:
    raise
  except Exception as e:
    raise FormatError(f"{path}: not a readable TIFF file ({e})") from e


def _tiff_frames(path: Path, axes: str, array: np.ndarray) -> list[np.ndarray]:
  """A tifffile series (axes such as 'YX', 'YXS', 'SYX', 'QYX', 'IYXS') as frames [Y, X(, S)]."""
  if "Y" not in axes or "X" not in axes:
    raise FormatError(f"{path}: unsupported TIFF layout (axes {axes!r}, shape {array.shape})")
  tail = [axes.index("Y"), axes.index("X")] + ([axes.index("S")] if "S" in axes else [])
  lead = [i for i in range(len(axes)) if i not in tail]
  array = np.transpose(array, lead + tail)
  return list(array.reshape((-1,) + array.shape[len(lead):]))


_PILLOW_LIMIT_LOCK = threading.Lock()


@contextlib.contextmanager
def _pillow_limit_replaced(replaced: bool = True) -> Iterator[None]:
  """Turns Pillow's own decompression-bomb check off where the caller checks sizes itself.

  Pillow's limit (PIL.Image.MAX_IMAGE_PIXELS) is a process-wide setting that
  warns at 89 Mpx and refuses at twice that inside Image.open, before the
  caller's own limit (which may be lower or higher) can speak. It is switched
  off only inside this block, under a lock, and put back on exit.
  """
  if not replaced:
    yield
    return
  from PIL import Image  # pylint: disable=g-import-not-at-top

  with _PILLOW_LIMIT_LOCK:
    saved = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None
    try:
      yield
    finally:
      Image.MAX_IMAGE_PIXELS = saved


def _gray_palette(pil) -> bool:
  """Whether every colour of a palette image's palette is a gray (as GIFs store gray)."""
  colors = np.frombuffer(bytes(pil.getpalette("RGB") or b""), np.uint8).reshape(-1, 3)
  return bool(len(colors)) and bool(np.all(colors == colors[:, :1]))


def _gray_if_channels_equal(array: np.ndarray) -> np.ndarray:
  """[H, W, 3|4] with R = G = B as [H, W] or [H, W, 2] (gray, alpha); others unchanged."""
  if array.ndim != 3 or array.shape[-1] not in (3, 4) or np.any(array[..., 1:3] != array[..., :1]):
    return array
  return array[..., 0] if array.shape[-1] == 3 else array[..., [0, 3]]


def _check_size(path: Path, shape_hw: tuple[int, int], max_pixels: int | None) -> None:
  h, w = int(shape_hw[0]), int(shape_hw[1])
  if h == 0 or w == 0:
    raise FormatError(f"{path}: zero-size image ({w}x{h})")
  if max_pixels is not None and h * w > max_pixels:
    raise FormatError(
        f"{path}: image of {w}x{h} = {h * w} pixels exceeds the limit of {max_pixels} pixels")


def _pil_to_array(pil) -> np.ndarray:
  mode = pil.mode
  if mode == "P" and _gray_palette(pil):
    pil = pil.convert("LA" if "transparency" in pil.info else "L")
  elif mode == "P":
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
  path = check_input_file(path)
  ext = _ext(path)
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
    raise FormatError(f"{path}: not a readable {ext[1:].upper()} file ({e})") from e
  if UNITS_KEY not in fields:
    return None
  units, full_scale = fields[UNITS_KEY], fields.get(FULL_SCALE_KEY, FULL_SCALE_GRAY)
  if units not in HEIGHT_UNITS:
    raise FormatError(f"{path}: unknown {UNITS_KEY} {units!r}; expected one of "
                      f"{', '.join(HEIGHT_UNITS)}")
  if not (isinstance(full_scale, (int, float)) and np.isfinite(full_scale) and full_scale > 0):
    raise FormatError(f"{path}: {FULL_SCALE_KEY} must be a positive number, got {full_scale!r}")
  return HeightRecord(str(units), float(full_scale))


def _check_units(units: str | None) -> None:
  if units is not None and units not in HEIGHT_UNITS:
    raise ValueError(f"units must be one of {', '.join(HEIGHT_UNITS)}, got {units!r}")


def read_height(path: str | os.PathLike, *, units: str | None = None) -> np.ndarray:
  """Reads a height map as float32 [H, W] in gray levels, by extension (module docstring).

  A 16-bit PNG is returned in gray levels (value / 257); an 8-bit PNG as is.
  EXR and TIFF files that record fraction units are multiplied by their
  recorded full scale. NaN values (no data) are preserved.

  Args:
    units: what a file without a record holds (.npy, other tools' EXR or
      TIFF): 'levels' (None: the default) or 'fraction'. A recorded unit
      that differs from an explicit `units` is an error. PNGs ignore it.
  """
  _check_units(units)
  path = Path(path)
  ext = _ext(path)
  check_input_file(path)
  record = height_record(path) if ext in (".exr", ".tif", ".tiff") else None
  if record is not None and units is not None and record.units != units:
    raise FormatError(f"{path}: file records {UNITS_KEY} {record.units!r}, not the {units!r} "
                      "asked for")
  if record is None:
    record = HeightRecord(units or "levels", FULL_SCALE_GRAY)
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
    array = raw.astype(np.float32) / LEVELS_PER_16BIT if raw.dtype == np.uint16 else raw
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
  if ext != ".png" and record.units == "fraction":
    return (array.astype(np.float64) * record.full_scale).astype(np.float32)
  return array.astype(np.float32)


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
  path = check_output_path(path, HEIGHT_EXTENSIONS)
  height_gray = np.asarray(height_gray, dtype=np.float32)
  if height_gray.ndim != 2:
    raise FormatError(f"{path}: expected [H, W] heights, got shape {height_gray.shape}")
  ext = _ext(path)
  stored = height_gray
  if units == "fraction" and ext != ".png":
    stored = (height_gray.astype(np.float64) / FULL_SCALE_GRAY).astype(np.float32)
  record = {UNITS_KEY: units, FULL_SCALE_KEY: FULL_SCALE_GRAY}
  if ext == ".exr":
    write_exr(path, stored, attributes=record)
  elif ext in (".tif", ".tiff"):
    write_tiff(path, stored, metadata=record)
  elif ext == ".npy":
    with atomic_output(path) as tmp:
      with open(tmp, "wb") as f:
        np.save(f, stored, allow_pickle=False)
  else:  # .png
    scaled = np.clip(np.round(np.nan_to_num(height_gray) * LEVELS_PER_16BIT), 0, 65535)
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
  check_input_file(path)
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
# Image headers (sizes before decoding) and textured meshes


class ImageHeader(NamedTuple):
  """What a raster file's header says: frame size (the largest, for TIFF), frames, format."""

  height: int
  width: int
  frames: int
  format: str  # as decoded, not by extension: 'PNG', 'JPEG', 'GIF', 'TIFF', 'BMP', 'MPO', ...


def image_header(path: str | os.PathLike) -> ImageHeader:
  """The header of a raster image, without decoding pixels.

  Lets callers refuse decompression bombs before reading; TIFFs are
  inspected with tifffile (frames = pages, and planes of stacks), others
  with Pillow (frames of GIF and APNG animations).

  Raises:
    FormatError: missing or unreadable file.
  """
  path = check_input_file(path)
  try:
    if _ext(path) in (".tif", ".tiff"):
      import tifffile  # pylint: disable=g-import-not-at-top

      with tifffile.TiffFile(path) as tif:
        sizes = [(int(np.prod([n for n, a in zip(s.shape, s.axes) if a not in "YXS"])),
                  s.shape[s.axes.index("Y")], s.shape[s.axes.index("X")])
                 for s in tif.series if "Y" in s.axes and "X" in s.axes]
        if not sizes and tif.pages:  # an odd layout (a zero-size image, ...): the first page
          page = tif.pages[0]
          sizes = [(len(tif.pages), int(page.imagelength), int(page.imagewidth))]
      if not sizes:
        raise FormatError(f"{path}: TIFF file has no image")
      return ImageHeader(max(h for _, h, _ in sizes), max(w for _, _, w in sizes),
                         sum(n for n, _, _ in sizes), "TIFF")
    from PIL import Image  # pylint: disable=g-import-not-at-top

    with _pillow_limit_replaced(), Image.open(path) as pil:  # the header only: no bomb to fear
      return ImageHeader(int(pil.height), int(pil.width), int(getattr(pil, "n_frames", 1)),
                         str(pil.format))
  except FormatError:
    raise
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


# ----------------------------------------------------------------------------
# Input policy: how a picture becomes gray levels to restore (used by `gdc restore`)

INPUT_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".gif")
DEFAULT_MAX_PIXELS = 50_000_000
MAX_FRAMES_PIXELS_FACTOR = 10  # all frames of an animation together: at most 10 x max_pixels


class InputError(FormatError):
  """An image that the restorer does not take as it is (color, no valid pixel, too large)."""


class GrayInput(NamedTuple):
  """An input image as the restorer needs it.

  levels: [H, W] b-bit levels to restore (uint8 for b <= 8, else uint16;
    0..2^b − 1, a step of 1), or float32 heights (gray levels) to write
    through when `passthrough`.
  mask: [H, W] bool validity from an alpha channel, or None (all valid).
  bits: the effective bit depth b of `levels` (detect_bits, or --bits); 16
    for 16-bit data written through, 0 for float data written through.
  jpeg: the file is a JPEG (decoded 8-bit; the JPEG model restores it).
  jpeg_table: its luma quantization table [8, 8] (gdc_jax.jpeg.read_luma_table;
    restore projects onto it), None otherwise or for a multi-frame file.
  gray_per_level, gray_offset: heights in the file's full-scale gray levels
    (0..255 = 0..1 of full scale, what write_height takes) are
    levels · gray_per_level + gray_offset; 1 and 0 for 8-bit data.
  """

  levels: np.ndarray
  mask: np.ndarray | None
  passthrough: bool
  bits: int = 8
  jpeg: bool = False
  gray_per_level: float = 1.0
  gray_offset: float = 0.0
  jpeg_table: np.ndarray | None = None

  def to_gray(self, heights) -> np.ndarray:
    """Restored heights in levels (float [.., H, W]) as full-scale gray levels, float32."""
    heights = np.asarray(heights, np.float64)
    if self.passthrough or (self.gray_per_level == 1.0 and self.gray_offset == 0.0):
      return heights.astype(np.float32)
    return (heights * self.gray_per_level + self.gray_offset).astype(np.float32)


class BitDepth(NamedTuple):
  """Effective bits b of integer data in a container of `container` bits: v = step·level + offset.

  step and offset are in container values (step 64, offset 0 for 10-bit data
  stored as multiples of 64 in 16 bits; step 65535/1023 for 10-bit data
  scaled to the full 16-bit range, whose values are then rounded).
  """

  bits: int
  container: int
  step: float
  offset: float


def _container_bits(values: np.ndarray) -> int:
  return 8 if values.dtype == np.uint8 or (values.size and int(values.max()) <= 255
                                           and values.dtype != np.uint16) else 16


def _fits_scaled(unique: np.ndarray, bits: int, container: int) -> bool:
  """Whether every value is round(level · (2^C − 1)/(2^b − 1)) for whole levels (full-range scaling)."""
  step = (2**container - 1) / (2**bits - 1)
  return bool(np.all(np.round(np.round(unique / step) * step) == unique))


def detect_depth(values: np.ndarray, container: int | None = None) -> BitDepth:
  """The effective bit depth of integer image data from the levels it uses (see BitDepth).

  With the distinct values u (n of them), g = the largest power of two that
  divides every difference of them, and b >= ceil(log2 n):
  * shifted data v = level·2^(C − b) + offset (b-bit data in the high bits,
    as most exporters write it): b = C − log2 g (g = 64 in 16 bits: 10),
    however few levels are used;
  * full-range scaled data v = round(level·(2^C − 1)/(2^b − 1)) (8-bit data
    as multiples of 257, or b bits stretched to 0..65535): the smallest b
    that reproduces every value;
  the smaller b of the two that fits, else b = C. A map that uses only every
  k-th level (k odd) is read at the depth of its step, not coarser.

  Args:
    values: integer array (uint8, uint16 or whole numbers 0..65535).
    container: the container's bits, default 8 for uint8 data, else 16.
  """
  values = np.asarray(values)
  container = int(container or _container_bits(values))
  unique = np.unique(values.astype(np.int64))
  if unique.size <= 1:  # a flat map: any depth explains it; keep its values as they are
    return BitDepth(container, container, 1.0, 0.0)
  g = int(np.gcd.reduce(np.diff(unique)))
  g &= -g  # its largest power-of-two factor
  shifted = BitDepth(max(1, container - g.bit_length() + 1), container, float(g),
                     float(unique[0] % g))
  for bits in range(max(1, int(np.ceil(np.log2(unique.size)))), shifted.bits):
    if _fits_scaled(unique, bits, container):
      return BitDepth(bits, container, (2**container - 1) / (2**bits - 1), 0.0)
  return shifted


def detect_bits(levels: np.ndarray) -> int:
  """Effective bits of integer image data: detect_depth(levels).bits (uint8: of 8, else of 16)."""
  return detect_depth(levels).bits


def depth_for_bits(values: np.ndarray, bits: int, container: int) -> BitDepth:
  """The BitDepth of data that the caller says holds `bits` bits (--bits), in `container` bits.

  Shifted (v = level · 2^(C − b)) when every value is a multiple of
  2^(C − b), the detected depth when it has these bits, else full-range
  scaling (values between levels are rounded to the nearest).
  """
  detected = detect_depth(values, container)
  if detected.bits == bits:
    return detected
  shift = 2**(container - bits)
  if np.all(np.asarray(values).astype(np.int64) % shift == 0):
    return BitDepth(bits, container, float(shift), 0.0)
  return BitDepth(bits, container, (2**container - 1) / (2**bits - 1), 0.0)


def _to_levels(values: np.ndarray, depth: BitDepth) -> np.ndarray:
  """Container values → b-bit levels round((v − offset)/step), uint8 (b <= 8) or uint16."""
  levels = np.round((values.astype(np.float64) - depth.offset) / depth.step)
  levels = np.clip(levels, 0, 2**depth.bits - 1)
  return levels.astype(np.uint8 if depth.bits <= 8 else np.uint16)


def _gray_input(values: np.ndarray, depth: BitDepth, mask, jpeg: bool = False) -> GrayInput:
  full_scale = FULL_SCALE_GRAY / (2**depth.container - 1)  # gray levels per container value
  return GrayInput(_to_levels(values, depth), mask, False, depth.bits, jpeg,
                   depth.step * full_scale, depth.offset * full_scale)


def check_bits(bits: int | None, container: int, name: str) -> None:
  """Refuses --bits below 1 or above the container's depth (InputError naming the file)."""
  if bits is not None and not 1 <= int(bits) <= container:
    raise InputError(f"{name}: --bits {bits} is outside 1..{container}, the depth of this "
                     f"{container}-bit image")


def _warn(message: str) -> None:
  warnings.warn(message, stacklevel=3)


def interpret_image(name: str, image: np.ndarray, *, force: bool = False,
                    bits: int | None = None, warn: Callable[[str], None] = _warn) -> GrayInput:
  """Turns a decoded image [H, W] or [H, W, C] into gray levels, mask and a mode.

  * 1 channel: gray. 2 (LA) or 4 (RGBA) channels: the last is alpha, and
    alpha > 0 is the validity mask.
  * RGB(A) with three equal channels: gray (warning); differing channels:
    refused (a color picture is not a height map).
  * uint8: restored as 8-bit (as `bits`-bit levels if given).
  * uint16: the effective bits b of the levels used (detect_depth, or
    `bits`); b < 16 (e.g. 8-bit data as multiples of 257, 10-bit data as
    multiples of 64): restored as b-bit levels. Data using all 16 bits, or
    float with non-integer values: written through as gray levels (v/257
    for uint16) unless force, which rounds to 8 bits first.
  * float of whole numbers: 8-bit levels when in 0..255 (b-bit levels when
    `bits` is given and they lie in 0..2^b − 1), else as above.

  Args:
    name: the file name, for messages.
    image: the decoded array (see read_input_frames).
    force: round data above 8-bit precision to 8 bits and restore it.
    bits: the effective bits the caller says the data has (--bits), 1..the
      container's depth (8 for uint8, 16 otherwise); None: detected.
    warn: called with each warning (default: warnings.warn).

  Raises:
    InputError: a color image, no valid pixel, an unsupported layout or
      dtype, or bits outside 1..the container's depth.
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
      raise InputError(f"{name}: alpha channel is zero everywhere, no valid pixel to restore")
    if mask.all():
      mask = None
  if image.ndim == 3:
    channels = image.shape[-1] + (alpha is not None)
    if image.shape[-1] == 3:
      spread = int(np.max(np.ptp(image.astype(np.float64), axis=-1), initial=0))
      if spread:
        raise InputError(
            f"{name}: color image (RGB channels differ by up to {spread} levels); a height map "
            "must be grayscale: convert it if its luminance really encodes height")
      warn(f"{name}: RGB image with three equal channels, read as grayscale")
      image = image[..., 0]
    elif image.shape[-1] != 1 or image.ndim != 3:
      raise InputError(f"{name}: unsupported image with {channels} channels")
    else:
      image = image[..., 0]
  if image.ndim != 2:
    raise InputError(f"{name}: unsupported image of shape {image.shape}")

  if image.dtype == np.bool_:
    image = image.astype(np.uint8) * 255
  if image.dtype == np.uint8:
    check_bits(bits, 8, name)
    if bits is None or bits == 8:
      return GrayInput(image, mask, False)
    return _gray_input(image, depth_for_bits(image, bits, 8), mask)
  if image.dtype == np.uint16 or (np.issubdtype(image.dtype, np.integer)
                                  and image.min() >= 0 and image.max() <= 65535):
    check_bits(bits, 16, name)
    values = image.astype(np.int64)
    depth = detect_depth(values, 16) if bits is None else depth_for_bits(values, bits, 16)
    if depth.bits < 16:
      if depth == BitDepth(8, 16, LEVELS_PER_16BIT, 0.0):
        warn(f"{name}: 16-bit image holds 8-bit data (all values multiples of 257), restoring it")
      elif bits is None:
        warn(f"{name}: 16-bit image holds {depth.bits}-bit data ({_depth_evidence(depth)}), "
             f"restoring it as {depth.bits}-bit (--bits N to say otherwise)")
      return _gray_input(values, depth, mask)
    heights = values.astype(np.float32) / LEVELS_PER_16BIT
    kind = "16-bit"
  elif np.issubdtype(image.dtype, np.floating):
    check_bits(bits, 16, name)
    heights = image.astype(np.float32)
    if not np.all(np.isfinite(heights)):
      raise InputError(f"{name}: image contains NaN or Inf values")
    whole = bool(np.all(heights == np.round(heights)))
    top = 255 if bits is None else 2**bits - 1
    if whole and heights.min() >= 0 and heights.max() <= top:
      if bits is None or bits == 8:
        return GrayInput(heights.astype(np.uint8), mask, False)
      return GrayInput(heights.astype(np.uint16 if bits > 8 else np.uint8), mask, False, bits,
                       False, FULL_SCALE_GRAY / top, 0.0)
    kind = "floating-point"
  else:
    raise InputError(f"{name}: unsupported sample type {image.dtype}")
  if kind == "floating-point" and whole:  # whole numbers, but not 8-bit levels
    what = (f"floating-point image of whole numbers {heights.min():g}..{heights.max():g} is "
            "outside the 8-bit range 0..255")
    to_8bit = ("clip", "clipping", "to 0..255")
  else:
    what = f"{kind} image is already above 8-bit precision"
    to_8bit = ("round", "rounding", "to 8 bits")
  if not force:
    warn(f"{name}: {what}; writing it through unchanged (use --force to {to_8bit[0]} it "
         f"{to_8bit[2]} and restore)")
    return GrayInput(heights, mask, True, 16 if kind == "16-bit" else 0)
  warn(f"{name}: --force: {to_8bit[1]} the {kind} image {to_8bit[2]} before restoring")
  from gdc_jax import quantize  # pylint: disable=g-import-not-at-top  (imports jax)

  return GrayInput(quantize.to_uint(heights), mask, False)


def _depth_evidence(depth: BitDepth) -> str:
  if depth.step == round(depth.step) and depth.step > 1:
    return f"all values {f'{depth.offset:g} + ' if depth.offset else ''}multiples of {depth.step:g}"
  return f"at most {2**depth.bits} levels spread over the {depth.container}-bit range"


def check_jpeg_input(path: str | os.PathLike, bits: int | None = None) -> None:
  """Refuses what the JPEG path cannot restore, from the file's frame header (gdc_jax.jpeg).

  A 12-bit (or other non-8-bit) JPEG, a CMYK JPEG, and a JPEG given
  `bits` other than 8 are InputErrors naming the file; non-JPEG files pass.
  """
  from gdc_jax import jpeg  # pylint: disable=g-import-not-at-top  (numpy only)

  path = check_input_path(path)
  with open(path, "rb") as f:
    header = jpeg.frame_header(f.read(1 << 20))
  if header is None:
    return
  precision, components = header
  if precision != 8:
    raise InputError(f"{path}: {precision}-bit JPEG is not supported (only 8-bit JPEG); save "
                     "it as a 16-bit PNG or TIFF")
  if components == 4:
    raise InputError(f"{path}: CMYK JPEG is not a height map; save it as grayscale")
  if bits is not None and bits != 8:
    raise InputError(f"{path}: --bits {bits} does not apply to a JPEG, which is always 8-bit")


def check_input_path(path: str | os.PathLike) -> Path:
  """`path` as a Path after checking it is a file with one of INPUT_EXTENSIONS."""
  path = check_input_file(path)
  if _ext(path) not in INPUT_EXTENSIONS:
    raise FormatError(f"{path}: unsupported input format {_ext(path) or '(none)'!r}; "
                      f"use one of {', '.join(INPUT_EXTENSIONS)}")
  return path


class InputFrames(NamedTuple):
  """A decoded input picture: its frames [H, W] or [H, W, C] (native dtype) and format."""

  frames: list[np.ndarray]
  format: str  # decoded, e.g. 'PNG', 'JPEG', 'GIF', 'TIFF' (see ImageHeader)


def read_input_frames(path: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS, *,
                      limit_name: str = "max_pixels") -> InputFrames:
  """Decoded frames of an input picture (one for still images), size-checked before decoding.

  Multi-frame files (animated GIF and APNG, multi-page TIFF) give every frame.

  Args:
    path: a file with one of INPUT_EXTENSIONS.
    max_pixels: refuse a larger frame (a decompression bomb?), from the header;
      all frames together may have MAX_FRAMES_PIXELS_FACTOR times as many.
    limit_name: how messages name `max_pixels` (the CLI says --max-pixels).

  Raises:
    FormatError: a missing, unreadable or unsupported file; InputError: too large.
  """
  path = check_input_path(path)
  header = image_header(path)
  height, width, frames = header.height, header.width, header.frames
  if height == 0 or width == 0:
    raise FormatError(f"{path}: zero-size image ({width}x{height})")
  if height * width > max_pixels:
    raise InputError(f"{path}: image of {width}x{height} = {height * width} pixels exceeds "
                     f"{limit_name} {max_pixels} (raise it if the file is trusted)")
  if frames * height * width > MAX_FRAMES_PIXELS_FACTOR * max_pixels:
    raise InputError(f"{path}: {frames} frames of {width}x{height} exceed "
                     f"{MAX_FRAMES_PIXELS_FACTOR} x {limit_name} {max_pixels}")
  return InputFrames(read_frames(path, max_pixels=max_pixels), header.format)


def read_gray_input(path: str | os.PathLike, *, force: bool = False,
                    max_pixels: int = DEFAULT_MAX_PIXELS, warn: Callable[[str], None] = _warn,
                    limit_name: str = "max_pixels", bits: int | None = None) -> list[GrayInput]:
  """The whole input policy: a picture file read as gray levels to restore, per frame.

  Reads the frames (read_input_frames), interprets each (interpret_image)
  and checks that all frames have one size and one mode (restored, or
  written through). A TIFF that records fraction units (a float output of
  `gdc restore`) is taken back to gray levels first. Each distinct warning is given once. JPEG
  content (by the decoded format, not the name) is marked ``jpeg`` (the JPEG
  model restores it); a 12-bit or CMYK JPEG, or `bits` other than 8 for a
  JPEG, is refused.

  Args:
    bits: the effective bits of the data (--bits); None: detected (interpret_image).

  Returns:
    One GrayInput per frame, all of one shape [H, W].

  Raises:
    FormatError, InputError: see read_input_frames and interpret_image.
  """
  check_jpeg_input(path, bits)
  frames, fmt = read_input_frames(path, max_pixels, limit_name=limit_name)
  record = height_record(path) if fmt == "TIFF" else None
  if record is not None and record.units == "fraction":  # our own float output, back in levels
    frames = [np.asarray(f, np.float64) * record.full_scale for f in frames]
  is_jpeg = fmt in ("JPEG", "MPO")
  given = set()
  def warn_once(message):
    if message not in given:
      given.add(message)
      warn(message)
  gray_inputs = [interpret_image(str(path), f, force=force, bits=bits, warn=warn_once)
                 for f in frames]
  if is_jpeg:
    from gdc_jax import jpeg  # pylint: disable=g-import-not-at-top  (numpy, Pillow)
    table = jpeg.read_luma_table(path) if len(gray_inputs) == 1 else None
    gray_inputs = [g._replace(jpeg=True, jpeg_table=table) for g in gray_inputs]
  shapes = {g.levels.shape for g in gray_inputs}
  if len(shapes) != 1:
    raise InputError(f"{path}: frames differ in size: {sorted(shapes)}")
  if len({g.passthrough for g in gray_inputs}) != 1:
    raise InputError(f"{path}: frames mix 8-bit data with data above 8-bit precision; "
                     "use --force to round them all to 8 bits")
  return gray_inputs
