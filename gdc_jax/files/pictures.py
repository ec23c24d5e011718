"""Pictures, decoded in one place: rasters, frames of animations, headers, orientation.

Every decoder here reads the size from the header first and refuses what
exceeds its pixel limit before decoding (decompression bombs), applies the
EXIF (or TIFF) orientation as Pillow's ImageOps.exif_transpose does, and
names the file and the cause when a picture cannot be read (a 12-bit or CMYK
JPEG says so, not "cannot identify image file"). Height files are read and
written by gdc_jax.files.formats, which uses these readers for PNG and TIFF.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import threading
from typing import Iterator, NamedTuple

import numpy as np

from gdc_jax.core import jpeg as jpeg_lib
from gdc_jax.files import atomic


def read_tiff(path: str | os.PathLike) -> np.ndarray:
  """The first image of a TIFF file (tifffile.imread), turned by its Orientation tag (oriented)."""
  import tifffile  # pylint: disable=g-import-not-at-top

  try:
    with tifffile.TiffFile(path) as tif:
      return oriented(np.asarray(tif.asarray()), _tiff_orientation(tif.series[0]))
  except Exception as e:
    raise atomic.FormatError(f"{path}: not a readable TIFF file ({e})") from e


def read_raster(path: str | os.PathLike, max_pixels: int | None = None) -> np.ndarray:
  """Reads a raster image with its native dtype: [H, W] or [H, W, C].

  The picture as shown: turned by its EXIF (or TIFF) orientation, as
  PIL.ImageOps.exif_transpose does (:func:`oriented`).

  Args:
    path: PNG, TIFF, BMP or JPEG file (the first frame of a GIF).
    max_pixels: refuse images with more pixels than this (decompression bombs).

  Raises:
    FormatError: unreadable, truncated, zero-size or too large; a 12-bit JPEG named as such.
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top

  path = Path(path)
  atomic.check_input_file(path)
  if atomic._ext(path) in (".tif", ".tiff"):
    array = read_tiff(path)
    _check_size(path, array.shape[:2], max_pixels)
    return array
  try:
    with _pillow_limit_replaced(max_pixels is not None), Image.open(path) as pil:
      _check_size(path, (pil.height, pil.width), max_pixels)
      pil.load()
      array = oriented(_pil_to_array(pil), exif_orientation(pil))
  except atomic.FormatError:
    raise
  except Exception as e:  # PIL raises many kinds (OSError, SyntaxError, ...).
    raise _unreadable(path, e) from e
  return array


def read_frames(path: str | os.PathLike, max_pixels: int | None = None) -> list[np.ndarray]:
  """Every frame of a raster image as arrays [H, W] or [H, W, C] (one for a still image).

  Animated GIF and APNG frames come composed as shown; a TIFF gives each of
  its pages (and planes of a stack), samples last: a planar RGB TIFF [3, H, W]
  is one [H, W, 3] frame. Frames are turned by the file's EXIF orientation
  (a TIFF series by its Orientation tag), as read_raster does.
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top
  from PIL import ImageSequence  # pylint: disable=g-import-not-at-top

  path = atomic.check_input_file(path)
  if atomic._ext(path) in (".tif", ".tiff"):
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
      orientation = exif_orientation(pil)  # the file's (EXIF is per file, not per frame)
  except atomic.FormatError:
    raise
  except Exception as e:  # PIL raises many kinds (OSError, SyntaxError, EOFError, ...).
    raise _unreadable(path, e) from e
  return [oriented(frame, orientation) for frame in frames]


def _read_tiff_frames(path: Path) -> list[np.ndarray]:
  import tifffile  # pylint: disable=g-import-not-at-top

  try:
    with tifffile.TiffFile(path) as tif:
      return [oriented(frame, _tiff_orientation(series)) for series in tif.series
              for frame in _tiff_frames(path, series.axes, series.asarray())]
  except atomic.FormatError:
    raise
  except Exception as e:
    raise atomic.FormatError(f"{path}: not a readable TIFF file ({e})") from e


# EXIF Orientation (tag 0x0112, also TIFF's): value → how the stored [H, W(, C)] pixels
# turn into the picture as shown (PIL.ImageOps.exif_transpose's transposes, in numpy).
ORIENTATION_TAG = 0x0112


_ORIENT = {
    2: lambda a: a[:, ::-1],  # mirrored left-right
    3: lambda a: a[::-1, ::-1],  # turned 180°
    4: lambda a: a[::-1],  # mirrored top-bottom
    5: lambda a: np.swapaxes(a, 0, 1),  # transposed
    6: lambda a: np.swapaxes(a, 0, 1)[:, ::-1],  # turned 90° clockwise to show
    7: lambda a: np.swapaxes(a, 0, 1)[::-1, ::-1],  # transverse
    8: lambda a: np.swapaxes(a, 0, 1)[::-1],  # turned 90° counter-clockwise to show
}


def oriented(array: np.ndarray, orientation: int) -> np.ndarray:
  """Stored pixels [H, W(, C)] as shown under EXIF `orientation` (1 or unknown: as they are)."""
  turn = _ORIENT.get(int(orientation))
  return array if turn is None else np.ascontiguousarray(turn(array))


def exif_orientation(pil) -> int:
  """The EXIF orientation (1..8) of an open Pillow image; 1 when it records none."""
  try:
    return int(pil.getexif().get(ORIENTATION_TAG, 1))
  except (TypeError, ValueError, SyntaxError, OSError):  # a damaged EXIF block: as stored
    return 1


def _tiff_orientation(series) -> int:
  tag = series.keyframe.tags.get(ORIENTATION_TAG)
  try:
    return 1 if tag is None else int(tag.value)
  except (TypeError, ValueError):
    return 1


def file_orientation(path: str | os.PathLike) -> int:
  """The EXIF orientation (1..8) of a picture file that Pillow opens (1: none; header only)."""
  from PIL import Image  # pylint: disable=g-import-not-at-top

  try:
    with _pillow_limit_replaced(), Image.open(path) as pil:
      return exif_orientation(pil)
  except Exception:  # pylint: disable=broad-except  (unreadable: the reader says why)
    return 1


def jpeg_frame_header(path: str | os.PathLike) -> tuple[int, int] | None:
  """(sample precision, components) of a JPEG file's frame header, or None (core.jpeg.frame_header)."""
  with open(path, "rb") as f:
    return jpeg_lib.frame_header(f.read(1 << 20))


def jpeg_precision_problem(header: tuple[int, int] | None) -> str | None:
  """Why a JPEG of this frame header cannot be decoded here (Pillow decodes 8-bit only), or None."""
  if header is None or header[0] == 8:
    return None
  return (f"{header[0]}-bit JPEG is not supported (only 8-bit JPEG); save it as a 16-bit PNG "
          "or TIFF")


def _unreadable(path: Path, error: Exception) -> atomic.FormatError:
  """The error of a picture the decoder refused: the JPEG's own reason when its header gives one."""
  try:
    reason = jpeg_precision_problem(jpeg_frame_header(path))
  except OSError:
    reason = None
  return atomic.FormatError(f"{path}: {reason or f'not a readable image ({error})'}")


def _tiff_frames(path: Path, axes: str, array: np.ndarray) -> list[np.ndarray]:
  """A tifffile series (axes such as 'YX', 'YXS', 'SYX', 'QYX', 'IYXS') as frames [Y, X(, S)]."""
  if "Y" not in axes or "X" not in axes:
    raise atomic.FormatError(f"{path}: unsupported TIFF layout (axes {axes!r}, shape {array.shape})")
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
    raise atomic.FormatError(f"{path}: zero-size image ({w}x{h})")
  if max_pixels is not None and h * w > max_pixels:
    raise atomic.FormatError(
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
  with Pillow (frames of GIF and APNG animations). Sizes are as stored,
  before any EXIF orientation turns them (read_raster).

  Raises:
    FormatError: missing or unreadable file (a 12-bit JPEG is named as such).
  """
  path = atomic.check_input_file(path)
  try:
    if atomic._ext(path) in (".tif", ".tiff"):
      import tifffile  # pylint: disable=g-import-not-at-top

      with tifffile.TiffFile(path) as tif:
        sizes = [(int(np.prod([n for n, a in zip(s.shape, s.axes) if a not in "YXS"])),
                  s.shape[s.axes.index("Y")], s.shape[s.axes.index("X")])
                 for s in tif.series if "Y" in s.axes and "X" in s.axes]
        if not sizes and tif.pages:  # an odd layout (a zero-size image, ...): the first page
          page = tif.pages[0]
          sizes = [(len(tif.pages), int(page.imagelength), int(page.imagewidth))]
      if not sizes:
        raise atomic.FormatError(f"{path}: TIFF file has no image")
      return ImageHeader(max(h for _, h, _ in sizes), max(w for _, _, w in sizes),
                         sum(n for n, _, _ in sizes), "TIFF")
    from PIL import Image  # pylint: disable=g-import-not-at-top

    with _pillow_limit_replaced(), Image.open(path) as pil:  # the header only: no bomb to fear
      return ImageHeader(int(pil.height), int(pil.width), int(getattr(pil, "n_frames", 1)),
                         str(pil.format))
  except atomic.FormatError:
    raise
  except Exception as e:  # PIL / tifffile raise many kinds.
    raise _unreadable(path, e) from e
