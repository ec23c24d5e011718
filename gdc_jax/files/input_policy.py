"""The input policy: how a picture (or an array) becomes gray levels to restore.

:func:`read_gray_input` is the whole policy for a file, built from
:func:`read_input_frames` (size limits before decoding, multi-frame files)
and :func:`interpret_image` (alpha as the validity mask, RGB with equal
channels as gray, other RGB refused; the effective bit depth of 16-bit data,
:func:`detect_depth`; data above 8-bit precision written through unless
forced; JPEG content marked with its quantization table). :func:`levels_input`
is the policy for the Python API's arrays of levels.

The policy says *why*: its messages name the caller's choices through a
:class:`Wording` (the CLI says ``--bits N``, the page its "Bits of the input"
menu), never a front end's flag by itself. The result, a :class:`GrayInput`,
is what gdc_jax.restoration.pipeline.restore takes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, NamedTuple, Sequence
import warnings

import numpy as np

from gdc_jax.core import jpeg as jpeg_lib  # `jpeg` names GrayInput's flag
from gdc_jax.core import quantize
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import pictures

# ----------------------------------------------------------------------------
# Input policy: how a picture becomes gray levels to restore (used by `gdc restore`)

INPUT_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".gif")
DEFAULT_MAX_PIXELS = 50_000_000
MAX_FRAMES_PIXELS_FACTOR = 10  # all frames of an animation together: at most 10 x max_pixels


class InputError(atomic.FormatError):
  """An image that the restorer does not take as it is (color, no valid pixel, too large)."""


class Wording(NamedTuple):
  """How a front end names the choices the policy's messages point to (they say why, not which flag).

  Each is a phrase placed into a message: `bits` names a bit depth the user
  gave ({bits} is the number), `bits_hint` how to give one, `force_hint` how
  to quantize data above 8-bit precision and restore it ({action} is what
  that does, e.g. "round it to 8 bits"; empty where the front end has no such
  choice), `max_pixels` the size limit.
  """

  bits: str = "bits={bits}"
  bits_hint: str = "pass bits=N to say otherwise"
  force_hint: str = "force=True to {action} and restore"
  max_pixels: str = "max_pixels"


LIBRARY_WORDING = Wording()


class GrayInput(NamedTuple):
  """An input image as the restorer needs it.

  levels: [H, W] b-bit levels to restore (uint8 for b <= 8, else uint16;
    0..2^b − 1, a step of 1), or float32 heights (gray levels) to write
    through when `passthrough`.
  mask: [H, W] bool validity from an alpha channel, or None (all valid).
  bits: the effective bit depth b of `levels` (detect_bits, or given by the caller); 16
    for 16-bit data written through, 0 for float data written through.
  jpeg: the file is a JPEG (decoded 8-bit; the JPEG model restores it).
  jpeg_table: its luma quantization table [8, 8] (gdc_jax.core.jpeg.read_luma_table;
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
  return 8 if values.dtype == np.uint8 or (values.size and values.dtype != np.uint16
                                           and int(values.max()) <= quantize.max_level(8)) else 16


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


def depth_for_bits(values: np.ndarray, bits: int, container: int, name: str = "values",
                   wording: Wording = LIBRARY_WORDING) -> BitDepth:
  """The BitDepth of data that the caller says holds `bits` bits, in `container` bits.

  The detected depth when it has these bits; else shifted (v = level ·
  2^(C − b)) when every value is a multiple of 2^(C − b); else levels in the
  low bits (step 1) when every value lies in 0..2^b − 1; else full-range
  scaling (v ≈ level · (2^C − 1)/(2^b − 1)). Whichever it is, distinct values
  stay distinct levels: `bits` never re-quantizes the data.

  Raises:
    InputError: the data uses more than 2^b distinct levels (the message says
      how many), or no layout keeps its values apart at b bits.
  """
  values = np.asarray(values).astype(np.int64)
  unique = np.unique(values)
  detected = detect_depth(values, container)
  given = wording.bits.format(bits=bits)
  if unique.size > 2**bits:
    raise InputError(f"{name}: {given} holds {2**bits} levels, but the image uses {unique.size} "
                     f"distinct levels (detected: {detected.bits}-bit data); restoring it at "
                     f"{bits} bits would merge them; give the bits the data has")
  if detected.bits == bits:
    return detected
  shift = 2**(container - bits)
  if np.all(unique % shift == 0):
    return BitDepth(bits, container, float(shift), 0.0)
  if unique[-1] <= 2**bits - 1:  # b-bit levels stored as they are (8-bit data in a 16-bit file)
    return BitDepth(bits, container, 1.0, 0.0)
  scaled = BitDepth(bits, container, (2**container - 1) / (2**bits - 1), 0.0)
  if np.unique(_to_levels(unique, scaled)).size != unique.size:
    raise InputError(f"{name}: the image's {unique.size} distinct values are not {bits}-bit "
                     f"levels (neither multiples of {shift}, nor within 0..{2**bits - 1}, nor "
                     f"{bits}-bit levels stretched to 0..{2**container - 1}): {given} would merge "
                     f"some (detected: {detected.bits}-bit data)")
  return scaled


def _to_levels(values: np.ndarray, depth: BitDepth) -> np.ndarray:
  """Container values → b-bit levels round((v − offset)/step), uint8 (b <= 8) or uint16."""
  levels = np.round((values.astype(np.float64) - depth.offset) / depth.step)
  levels = np.clip(levels, 0, 2**depth.bits - 1)
  return levels.astype(np.uint8 if depth.bits <= 8 else np.uint16)


def _gray_input(values: np.ndarray, depth: BitDepth, mask, jpeg: bool = False) -> GrayInput:
  full_scale = quantize.MAX_LEVEL_8BIT / (2**depth.container - 1)  # gray levels per container value
  return GrayInput(_to_levels(values, depth), mask, False, depth.bits, jpeg,
                   depth.step * full_scale, depth.offset * full_scale)


def check_bits(bits: int | None, container: int, name: str,
               wording: Wording = LIBRARY_WORDING) -> None:
  """Refuses given bits below 1 or above the container's depth (InputError naming the file)."""
  if bits is not None and not 1 <= int(bits) <= container:
    raise InputError(f"{name}: {wording.bits.format(bits=bits)} is outside 1..{container}, the "
                     f"depth of this {container}-bit image")


def _warn(message: str) -> None:
  warnings.warn(message, stacklevel=3)


def interpret_image(name: str, image: np.ndarray, *, force: bool = False,
                    bits: int | None = None, warn: Callable[[str], None] = _warn,
                    wording: Wording = LIBRARY_WORDING) -> GrayInput:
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
    bits: the effective bits the caller says the data has, 1..the
      container's depth (8 for uint8, 16 otherwise); None: detected. Never
      fewer than the data uses (depth_for_bits): it names a layout, it does
      not re-quantize.
    warn: called with each warning (default: warnings.warn).
    wording: how the messages name the caller's choices (Wording).

  Raises:
    InputError: a color image, no valid pixel, an unsupported layout or
      dtype, bits outside 1..the container's depth, or bits that cannot hold
      the levels the image uses.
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
    image = image.astype(np.uint8) * quantize.max_level(8)
  if image.dtype == np.uint8:
    check_bits(bits, 8, name, wording)
    if bits is None or bits == 8:
      return GrayInput(image, mask, False)
    return _gray_input(image, depth_for_bits(image, bits, 8, name, wording), mask)
  if image.dtype == np.uint16 or (np.issubdtype(image.dtype, np.integer)
                                  and image.min() >= 0 and image.max() <= 65535):
    check_bits(bits, 16, name, wording)
    values = image.astype(np.int64)
    depth = (detect_depth(values, 16) if bits is None
             else depth_for_bits(values, bits, 16, name, wording))
    if depth.bits < 16:
      # What was found, not what is done with it: the restore decides that (a 12-bit input is
      # written through under the shipped models, gdc_jax.restoration.pipeline.written_through).
      if depth == BitDepth(8, 16, formats.LEVELS_PER_16BIT, 0.0):
        warn(f"{name}: 16-bit image holds 8-bit data (all values multiples of 257), read as "
             "8-bit levels")
      elif bits is None:
        warn(f"{name}: 16-bit image holds {depth.bits}-bit data ({_depth_evidence(depth)}), "
             f"read as {depth.bits}-bit levels ({wording.bits_hint})")
      return _gray_input(values, depth, mask)
    heights = values.astype(np.float32) / formats.LEVELS_PER_16BIT
    kind = "16-bit"
  elif np.issubdtype(image.dtype, np.floating):
    check_bits(bits, 16, name, wording)
    heights = image.astype(np.float32)
    if not np.all(np.isfinite(heights)):
      raise InputError(f"{name}: image contains NaN or Inf values")
    whole = bool(np.all(heights == np.round(heights)))
    top = quantize.max_level(8) if bits is None else 2**bits - 1
    if whole and heights.min() >= 0 and heights.max() <= top:
      if bits is None or bits == 8:
        return GrayInput(heights.astype(np.uint8), mask, False)
      return GrayInput(heights.astype(np.uint16 if bits > 8 else np.uint8), mask, False, bits,
                       False, quantize.MAX_LEVEL_8BIT / top, 0.0)
    if whole and bits is not None:  # the caller's bits cannot hold these levels
      raise InputError(f"{name}: {wording.bits.format(bits=bits)}: the image's whole numbers "
                       f"{heights.min():g}..{heights.max():g} are outside the {bits}-bit range "
                       f"0..{top}")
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
    action = f"{to_8bit[0]} it {to_8bit[2]}"
    hint = f" ({wording.force_hint.format(action=action)})" if wording.force_hint else ""
    warn(f"{name}: {what}; writing it through unchanged{hint}")
    return GrayInput(heights, mask, True, 16 if kind == "16-bit" else 0)
  warn(f"{name}: {to_8bit[1]} the {kind} image {to_8bit[2]} before restoring, as asked")
  return GrayInput(quantize.to_uint(heights), mask, False)


def _depth_evidence(depth: BitDepth) -> str:
  if depth.step == round(depth.step) and depth.step > 1:
    return f"all values {f'{depth.offset:g} + ' if depth.offset else ''}multiples of {depth.step:g}"
  return f"at most {2**depth.bits} levels spread over the {depth.container}-bit range"


# EXIF orientations (pictures.oriented) whose turn transposes the stored pixels, and the
# stored axes (0 rows, 1 columns) it reverses.
_TRANSPOSING = (5, 6, 7, 8)
_REVERSED_AXES = {2: (1,), 3: (0, 1), 4: (0,), 5: (), 6: (0,), 7: (0, 1), 8: (1,)}


def _oriented_table(name: str, table: np.ndarray, orientation: int, shown_shape: tuple[int, ...],
                    warn: Callable[[str], None]) -> np.ndarray | None:
  """The JPEG luma table for the picture as shown (turned by its EXIF orientation), or None.

  The DCT cells are the stored 8×8 blocks': a transposing turn transposes
  the table (F(Bᵀ) = F(B)ᵀ), a mirror flips signs of odd coefficients (the
  cells are symmetric, so it keeps the table). The blocks stay the shown
  picture's blocks from its top-left corner only when every reversed stored
  side is a multiple of 8; otherwise the projection is dropped (warned).
  """
  if orientation not in _REVERSED_AXES:
    return table
  stored = shown_shape[::-1] if orientation in _TRANSPOSING else shown_shape
  if any(stored[axis] % jpeg_lib.BLOCK for axis in _REVERSED_AXES[orientation]):
    warn(f"{name}: EXIF orientation {orientation} turns the JPEG's 8x8 blocks off the picture's "
         "grid (a side is not a multiple of 8); restoring it without the DCT-cell projection")
    return None
  return table.T.copy() if orientation in _TRANSPOSING else table


def check_jpeg_input(path: str | os.PathLike, bits: int | None = None,
                     wording: Wording = LIBRARY_WORDING) -> None:
  """Refuses what the JPEG path cannot restore, from the file's frame header (gdc_jax.core.jpeg).

  A 12-bit (or other non-8-bit) JPEG, a CMYK JPEG, and a JPEG given
  `bits` other than 8 are InputErrors naming the file; non-JPEG files pass.
  """
  path = check_input_path(path)
  header = pictures.jpeg_frame_header(path)
  if header is None:
    return
  problem = pictures.jpeg_precision_problem(header)
  if problem is not None:
    raise InputError(f"{path}: {problem}")
  if header[1] == 4:
    raise InputError(f"{path}: CMYK JPEG is not a height map; save it as grayscale")
  if bits is not None and bits != 8:
    raise InputError(f"{path}: {wording.bits.format(bits=bits)} does not apply to a JPEG, which "
                     "is always 8-bit")


def check_input_path(path: str | os.PathLike) -> Path:
  """`path` as a Path after checking it is a file with one of INPUT_EXTENSIONS."""
  path = atomic.check_input_file(path)
  if atomic._ext(path) not in INPUT_EXTENSIONS:
    raise atomic.FormatError(f"{path}: unsupported input format {atomic._ext(path) or '(none)'!r}; "
                      f"use one of {', '.join(INPUT_EXTENSIONS)}")
  return path


class InputFrames(NamedTuple):
  """A decoded input picture: its frames [H, W] or [H, W, C] (native dtype) and format."""

  frames: list[np.ndarray]
  format: str  # decoded, e.g. 'PNG', 'JPEG', 'GIF', 'TIFF' (see ImageHeader)


def read_input_frames(path: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS, *,
                      wording: Wording = LIBRARY_WORDING) -> InputFrames:
  """Decoded frames of an input picture (one for still images), size-checked before decoding.

  Multi-frame files (animated GIF and APNG, multi-page TIFF) give every frame.

  Args:
    path: a file with one of INPUT_EXTENSIONS.
    max_pixels: refuse a larger frame (a decompression bomb?), from the header;
      all frames together may have MAX_FRAMES_PIXELS_FACTOR times as many.
    wording: how messages name `max_pixels` (Wording.max_pixels).

  Raises:
    FormatError: a missing, unreadable or unsupported file; InputError: too large.
  """
  path = check_input_path(path)
  header = pictures.image_header(path)
  height, width, frames = header.height, header.width, header.frames
  if height == 0 or width == 0:
    raise atomic.FormatError(f"{path}: zero-size image ({width}x{height})")
  if height * width > max_pixels:
    raise InputError(f"{path}: image of {width}x{height} = {height * width} pixels exceeds "
                     f"{wording.max_pixels} {max_pixels} (raise it if the file is trusted)")
  if frames * height * width > MAX_FRAMES_PIXELS_FACTOR * max_pixels:
    raise InputError(f"{path}: {frames} frames of {width}x{height} exceed "
                     f"{MAX_FRAMES_PIXELS_FACTOR} x {wording.max_pixels} {max_pixels}")
  return InputFrames(pictures.read_frames(path, max_pixels=max_pixels), header.format)


def read_gray_input(path: str | os.PathLike, *, force: bool = False,
                    max_pixels: int = DEFAULT_MAX_PIXELS, warn: Callable[[str], None] = _warn,
                    wording: Wording = LIBRARY_WORDING, bits: int | None = None) -> list[GrayInput]:
  """The whole input policy: a picture file read as gray levels to restore, per frame.

  Reads the frames (read_input_frames), interprets each (interpret_image)
  and checks that all frames have one size and one mode (restored, or
  written through). A TIFF that records fraction units (a float output of
  `gdc restore`) is taken back to gray levels first. Each distinct warning is given once. JPEG
  content (by the decoded format, not the name) is marked ``jpeg`` (the JPEG
  model restores it); a 12-bit or CMYK JPEG, or `bits` other than 8 for a
  JPEG, is refused. Pictures are read as shown, turned by their EXIF
  orientation (pictures.read_frames); a JPEG's table is turned with them
  (its projection dropped, with a warning, when the turn moves its blocks
  off the grid).

  Args:
    bits: the effective bits of the data the caller gives; None: detected (interpret_image).
    wording: how the messages name the caller's choices (Wording).

  Returns:
    One GrayInput per frame, all of one shape [H, W].

  Raises:
    FormatError, InputError: see read_input_frames and interpret_image.
  """
  check_jpeg_input(path, bits, wording)
  frames, fmt = read_input_frames(path, max_pixels, wording=wording)
  record = formats.height_record(path) if fmt == "TIFF" else None
  if record is not None and record.units == "fraction":  # our own float output, back in levels
    frames = [np.asarray(f, np.float64) * record.full_scale for f in frames]
  is_jpeg = fmt in ("JPEG", "MPO")
  given = set()
  def warn_once(message):
    if message not in given:
      given.add(message)
      warn(message)
  gray_inputs = [interpret_image(str(path), f, force=force, bits=bits, warn=warn_once,
                                 wording=wording)
                 for f in frames]
  if is_jpeg:
    table = jpeg_lib.read_luma_table(path) if len(gray_inputs) == 1 else None
    if table is not None:
      table = _oriented_table(str(path), table, pictures.file_orientation(path),
                              gray_inputs[0].levels.shape, warn_once)
    gray_inputs = [g._replace(jpeg=True, jpeg_table=table) for g in gray_inputs]
  shapes = {g.levels.shape for g in gray_inputs}
  if len(shapes) != 1:
    raise InputError(f"{path}: frames differ in size: {sorted(shapes)}")
  if len({g.passthrough for g in gray_inputs}) != 1:
    action = "round them all to 8 bits"
    hint = f" ({wording.force_hint.format(action=action)})" if wording.force_hint else ""
    raise InputError(f"{path}: frames mix 8-bit data with data above 8-bit precision{hint}")
  return gray_inputs


# ----------------------------------------------------------------------------
# Arrays: the Python API's inputs (levels, not file containers)


def levels_input(gray, *, bits: int | None = None, mask=None, jpeg: bool = False,
                 jpeg_table=None) -> tuple[GrayInput, BitDepth | None]:
  """An array of levels [H, W] or [N, H, W] as a GrayInput, and the container depth it was read at.

  uint8: 8-bit levels. uint16: the step is detected (detect_depth, e.g.
  10-bit data as multiples of 64) and the levels are value/step; data with a
  step of 1 are levels whose own range says the bits (at least 8). Floats:
  whole levels, 8-bit up to 255, else the bits of the largest value. `bits`
  overrides the detection (levels with a step of 1 in 0..2^b − 1).

  Refused with a hint, as what they most often are: a trailing axis of 1, 3
  or 4 ([H, W, C]: a picture with channels, not N images of W×C pixels; to
  restore images that narrow, pass each [H, W] image alone); floats that are
  not whole levels (fractions in 0..1: levels / 255; others: heights already
  float, nothing to restore); NaN or infinite values.

  Returns:
    (GrayInput, depth): depth is the BitDepth of a uint16 array with a
    detected step (restored heights go back to container values as
    h·step + offset), else None.

  Raises:
    InputError: a shape, dtype, bit depth or value that is not levels, named.
  """
  gray = np.asarray(gray)
  if gray.ndim == 3 and gray.shape[-1] in (1, 3, 4) and gray.shape[0] > 1:
    _refuse_channels(gray.shape)
  if gray.ndim not in (2, 3):
    raise InputError(f"gray must be [H, W] or [N, H, W], got shape {gray.shape}")
  if gray.dtype == np.bool_ or not (np.issubdtype(gray.dtype, np.integer)
                                    or np.issubdtype(gray.dtype, np.floating)):
    raise InputError(f"gray must hold numbers (gray levels), got dtype {gray.dtype}")
  if bits is not None and not 1 <= int(bits) <= 16:
    raise InputError(f"bits must be in 1..16, got {bits}")
  if np.issubdtype(gray.dtype, np.floating):
    _check_float_levels(gray, bits)
  if jpeg and bits not in (None, 8):
    raise InputError(f"a JPEG is 8-bit; bits={bits} does not apply to it")
  if jpeg_table is not None and not jpeg:
    raise InputError("jpeg_table is for a decoded JPEG: pass jpeg=True")
  depth = None
  if bits is None and gray.dtype == np.uint16:
    depth = detect_depth(gray, 16)
    if depth.step == 1.0:  # levels with a step of 1: their own range says the bits
      depth = None
      bits = max(8, int(gray.max(initial=0)).bit_length())
    else:
      bits = depth.bits
      gray = np.round((gray.astype(np.float64) - depth.offset) / depth.step)
  elif bits is None:
    top = float(gray.max(initial=0)) if gray.size else 0.0
    bits = 8 if top <= quantize.max_level(8) else min(16, int(np.ceil(np.log2(top + 1))))
  top_level = 2**int(bits) - 1
  if gray.size and (gray.min() < 0 or gray.max() > top_level):
    raise InputError(f"gray of dtype {gray.dtype} has values {gray.min():g}..{gray.max():g}, "
                     f"outside the {bits}-bit range 0..{top_level}")
  table = None if jpeg_table is None else np.asarray(jpeg_table)
  return GrayInput(gray, mask, False, int(bits), bool(jpeg), jpeg_table=table), depth


def _refuse_channels(shape: tuple[int, ...]) -> None:
  """The error for gray [H, W, C] with C in (1, 3, 4): a picture's channels, not N images."""
  reads_as = (f"gray has shape {shape}, which reads as {shape[0]} images of "
              f"{shape[1]}x{shape[2]} pixels")
  if shape[-1] == 1:
    raise InputError(f"{reads_as}; for one [H, W, 1] image pass gray[..., 0]")
  kind, alpha = ("RGB", "") if shape[-1] == 3 else ("RGBA", ", and mask=gray[..., 3] > 0 for its alpha")
  raise InputError(f"{reads_as}; for one {kind} picture convert it to gray first "
                   f"(Image.open(path).convert('L'), or gray[..., 0] when its channels are "
                   f"equal{alpha}); for images {shape[2]} pixels wide restore each [H, W] alone")


def _check_float_levels(gray: np.ndarray, bits: int | None) -> None:
  """Refuses float gray that is not levels: NaN or Inf (counted), or values that are not whole."""
  finite = np.isfinite(gray)
  if not finite.all():
    nans = int(np.isnan(gray).sum())
    counts = [f"{what} at {n}" for what, n in (("NaN", nans),
                                               ("infinite", gray.size - int(finite.sum()) - nans)) if n]
    raise InputError(f"gray is {' and '.join(counts)} of its {gray.size} pixels: levels must be "
                     "finite (set those pixels to any level and pass mask=np.isfinite(gray) to "
                     "leave them as they are)")
  fractional = gray != np.round(gray)
  if not fractional.any():
    return
  count, example = int(fractional.sum()), float(gray[fractional].flat[0])
  if gray.min() >= 0 and gray.max() <= 1:
    top = quantize.max_level(8) if bits is None else 2**int(bits) - 1
    raise InputError(f"gray holds fractions in 0..1 ({count} of {gray.size} pixels not whole, "
                     f"e.g. {example:g}), not gray levels; if they are levels / {top}, multiply "
                     f"by {top}: restore(np.round(gray * {top}))")
  raise InputError(f"gray holds {count} of {gray.size} pixels that are not whole levels (e.g. "
                   f"{example:g}): already float heights, nothing to restore; restore takes "
                   "quantized levels (whole numbers)")


def stack_frames(frames: Sequence[GrayInput]) -> GrayInput:
  """The frames of one file (one size, one depth) as one GrayInput of levels [N, H, W]."""
  first = frames[0]
  masks = [g.mask for g in frames]
  mask = None if all(m is None for m in masks) else np.stack(
      [np.ones(first.levels.shape, bool) if m is None else m for m in masks])
  return first._replace(levels=np.stack([g.levels for g in frames]), mask=mask)
