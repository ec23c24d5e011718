"""JPEG-compressed 8-bit height maps: the degradation, and the bound of its residual.

A JPEG height map is h_j = D(E_q(h_g)): the 8-bit map h_g = round(h_o)
encoded at quality q and decoded (Pillow, one gray channel, so no chroma
subsampling). Its error h_o − h_j is rounding plus the loss of the DCT
quantization: not bounded by 0.5, so the consistency round(ĥ) == h_g of the
rounding model does not hold, and the JPEG model's residual is bounded by
JPEG_RESIDUAL_BOUND instead (see there).

Training draws q ~ U{quality_min..quality_max} per patch and encodes the
quantized patch on the fly (gdc_jax.data.make_patch, config.jpeg_quality_*).
"""

from __future__ import annotations

import io as _io

import numpy as np

# Residual bound c of the JPEG model, Φ = c·tanh(·), in gray levels. Measured on
# 800 training patches of 64² (/work/notes/candidates/data with the augmentation
# of experiments/configs/jpeg.py), |h_o − h_j| on the relief at quality 60 (the
# lowest trained): median 0.68, 90th percentile 2.2, 99th 7.0, 99.9th 19
# levels (q95: 0.29, 0.88, 2.4, 4.5). The tail is JPEG ringing at the relief's
# height discontinuities. c = 8 covers the 99th percentile at q60; the rare
# larger errors at jumps are left partly uncorrected rather than widening
# the bound (a wider tanh is less precise on the common sub-level errors).
JPEG_RESIDUAL_BOUND = 8.0
# Quality range of the training degradation (Pillow's 1..95 scale goes to 100).
QUALITY_MIN, QUALITY_MAX = 60, 98


def jpeg_roundtrip(levels_uint8: np.ndarray, quality: int) -> np.ndarray:
  """D(E_q(levels)): an 8-bit gray map [H, W] encoded as JPEG at `quality` and decoded, uint8.

  Args:
    levels_uint8: [H, W] uint8 (or whole numbers 0..255).
    quality: Pillow's JPEG quality, 1..100.
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top

  levels = np.asarray(levels_uint8)
  if levels.ndim != 2:
    raise ValueError(f"jpeg_roundtrip expects [H, W] gray levels, got shape {levels.shape}")
  if not 1 <= int(quality) <= 100:
    raise ValueError(f"JPEG quality must be in 1..100, got {quality}")
  if levels.dtype != np.uint8:
    levels = np.clip(np.round(levels), 0, 255).astype(np.uint8)
  buffer = _io.BytesIO()
  Image.fromarray(levels, mode="L").save(buffer, format="JPEG", quality=int(quality))
  buffer.seek(0)
  with Image.open(buffer) as decoded:
    return np.asarray(decoded.convert("L"), np.uint8)


def degrade(height_gray: np.ndarray, quality: int) -> np.ndarray:
  """h_j = D(E_q(round(h_o))) as float32 gray levels, from float heights h_o [H, W] (0..255)."""
  levels = np.clip(np.round(np.asarray(height_gray, np.float64)), 0, 255).astype(np.uint8)
  return jpeg_roundtrip(levels, quality).astype(np.float32)


# Start-of-frame markers (baseline, extended, progressive, lossless; not DHT/JPG/DAC).
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def frame_header(data: bytes) -> tuple[int, int] | None:
  """(sample precision in bits, number of components) from a JPEG's start-of-frame, or None.

  Read from the bytes, before any decoder: Pillow decodes 8-bit JPEG only, so
  a 12-bit file must be named as such rather than fail inside the decoder;
  4 components is CMYK (or YCCK). None: not a JPEG, or no frame header.
  """
  if data[:2] != b"\xff\xd8":
    return None
  pos = 2
  while pos + 4 <= len(data):
    if data[pos] != 0xFF:
      return None
    marker = data[pos + 1]
    if marker == 0xFF:  # fill byte
      pos += 1
      continue
    if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
      pos += 2
      continue
    length = int.from_bytes(data[pos + 2:pos + 4], "big")
    if marker in _SOF_MARKERS and pos + 10 <= len(data):
      return data[pos + 4], data[pos + 9]
    if marker == 0xDA:  # start of scan before any frame header
      return None
    pos += 2 + length
  return None
