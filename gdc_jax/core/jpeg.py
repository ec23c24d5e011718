"""JPEG-compressed 8-bit height maps: the degradation, and the bound of its residual.

A JPEG height map is h_j = D(E_q(h_g)): the 8-bit map h_g = round(h_o)
encoded at quality q and decoded (Pillow, one gray channel, so no chroma
subsampling). Its error h_o − h_j is rounding plus the loss of the DCT
quantization: not bounded by 0.5, so the consistency round(ĥ) == h_g of the
rounding model does not hold. The JPEG model's residual is bounded by
JPEG_RESIDUAL_BOUND instead (see there), and its output is projected onto the
maps that encode to the same DCT coefficients (the JPEG analogue of the
clip: "JPEG consistency" below, :func:`project_coefficients`).

Training draws q ~ U{quality_min..quality_max} per patch and encodes the
quantized patch on the fly (gdc_jax.training.data.make_patch, config.jpeg_quality_*).
"""

from __future__ import annotations

import functools
import io as _io

import numpy as np

from gdc_jax.core import quantize

# Residual bound c of the JPEG model, Φ = c·tanh(·), in gray levels. Measured on
# 800 training patches of 64² (the data of experiments/studies/candidates_2026_12_14.md
# with the augmentation of experiments/configs/jpeg.py), |h_o − h_j| on the relief
# at quality 60 (the lowest trained): median 0.68, 90th percentile 2.2, 99th 7.0,
# 99.9th 19 levels (q95: 0.29, 0.88, 2.4, 4.5). The tail is JPEG ringing at the relief's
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
    levels = np.clip(np.round(levels), 0, quantize.max_level(8)).astype(np.uint8)
  buffer = _io.BytesIO()
  Image.fromarray(levels, mode="L").save(buffer, format="JPEG", quality=int(quality))
  buffer.seek(0)
  with Image.open(buffer) as decoded:
    return np.asarray(decoded.convert("L"), np.uint8)


def degrade(height_gray: np.ndarray, quality: int) -> np.ndarray:
  """h_j = D(E_q(round(h_o))) as float32 gray levels, from float heights h_o [H, W] (0..255)."""
  levels = np.clip(np.round(np.asarray(height_gray, np.float64)), 0, quantize.max_level(8))
  levels = levels.astype(np.uint8)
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


# --- JPEG consistency: the quantization cells of the DCT coefficients ------------------
#
# Baseline JPEG codes each 8×8 block B of h_g − 128 (blocks from the top-left
# corner; partial ones at the right and bottom are filled by edge replication)
# as k = round(F(B)/Q), with F the orthonormal 2-D DCT-II (the standard's
# FDCT, ¼·C(u)C(v)·Σ cos·cos; F(B) = D·B·Dᵀ, :func:`dct_matrix`) and
# Q the 8×8 quantization table in the file. Any map that encodes to the same
# file has F(B) in the cell (k − ½)Q ≤ F ≤ (k + ½)Q, the JPEG analogue of
# |ĥ − h_g| ≤ ½ for rounding. F is orthonormal, so clipping F(ĥ) to the cells
# is the Euclidean projection onto that set (:func:`project_coefficients`).
# k is not stored by the decoder; it is read back as round(F(h_j − 128)/Q)
# from the decoded map h_j, exact up to the decoder's rounding to 8 bits
# (an error of ~0.29 per coefficient, below ½Q for Q ≥ 1 mostly; a
# coefficient read one cell off is then projected into that neighbour cell).

BLOCK = 8


@functools.lru_cache(maxsize=128)
def _pillow_table(quality: int) -> tuple[float, ...]:
  """The 64 entries of table 0 of an 8×8 JPEG that Pillow writes at `quality` (cached)."""
  from PIL import Image  # pylint: disable=g-import-not-at-top

  buffer = _io.BytesIO()
  Image.fromarray(np.zeros((BLOCK, BLOCK), np.uint8), mode="L").save(
      buffer, format="JPEG", quality=int(quality))
  buffer.seek(0)
  with Image.open(buffer) as image:
    return tuple(float(v) for v in image.quantization[0])


def quantization_table(quality: int) -> np.ndarray:
  """The luma quantization table Q [8, 8] (natural order) that Pillow writes at `quality`."""
  if not 1 <= int(quality) <= 100:
    raise ValueError(f"JPEG quality must be in 1..100, got {quality}")
  return np.asarray(_pillow_table(int(quality)), np.float64).reshape(BLOCK, BLOCK)


def read_luma_table(path) -> np.ndarray | None:
  """The luma quantization table [8, 8] of a baseline JPEG file, or None (not a JPEG / none).

  Pillow lists the tables in natural (row-major) order since 6.0; table 0 is
  the luma (or the only gray) component's in every file our writers make.
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top

  with Image.open(path) as image:
    tables = getattr(image, "quantization", None) or {}
    if 0 not in tables or len(tables[0]) != BLOCK * BLOCK:
      return None
    return np.asarray(tables[0], np.float64).reshape(BLOCK, BLOCK)


def dct_matrix() -> np.ndarray:
  """The orthonormal 8-point DCT-II matrix D, F(B) = D·B·Dᵀ: D[u, i] = c(u)·cos((2i + 1)uπ/16)."""
  u, i = np.mgrid[0:BLOCK, 0:BLOCK]
  scale = np.where(u == 0, np.sqrt(1.0 / BLOCK), np.sqrt(2.0 / BLOCK))
  return scale * np.cos((2 * i + 1) * u * np.pi / (2 * BLOCK))


def _project(xp, estimate, decoded, tables):
  """The projection of :func:`project_coefficients` on [B, H, W] maps with xp = numpy or jax.numpy."""
  b, height, width = estimate.shape
  h, w = height - height % BLOCK, width - width % BLOCK
  if h and w:
    d = xp.asarray(dct_matrix(), estimate.dtype)

    def dct(x):  # F of each whole block of x − 128: [B, H/8, 8, W/8, 8] (u at axis 2, v at 4)
      blocks = (x[:, :h, :w] - 128.0).reshape(b, h // BLOCK, BLOCK, w // BLOCK, BLOCK)
      return xp.einsum("ui,bminj,vj->bmunv", d, blocks, d)

    q = xp.asarray(tables, estimate.dtype)[:, None, :, None, :]
    k = xp.round(dct(decoded) / q)
    coeffs = xp.clip(dct(estimate), (k - 0.5) * q, (k + 0.5) * q)
    inner = xp.einsum("ui,bmunv,vj->bminj", d, coeffs, d).reshape(b, h, w) + 128.0
    top = xp.concatenate([inner, estimate[:, :h, w:]], axis=2)
    estimate = xp.concatenate([top, estimate[:, h:, :]], axis=1)
  return xp.clip(estimate, -0.5, quantize.MAX_LEVEL_8BIT + 0.5)


def project_coefficients(estimate: np.ndarray, decoded: np.ndarray,
                         table: np.ndarray) -> np.ndarray:
  """ĥ projected onto the maps that JPEG-encode like `decoded` (module note above).

    F(ĥ) ← clip(F(ĥ), (k − ½)Q, (k + ½)Q),   k = round(F(h_j)/Q),   per whole 8×8 block,
  then ĥ clipped to the 8-bit range [−½, 255.5]: the exact Euclidean
  projection onto that set. Blocks cut by the right or bottom edge are left
  as they are: the encoder filled them with replicated edge pixels, so their
  set is not a box in F. float32 [H, W].
  """
  estimate = np.asarray(estimate, np.float64)
  decoded = np.asarray(decoded, np.float64)
  table = np.asarray(table, np.float64)
  if estimate.ndim != 2 or estimate.shape != decoded.shape:
    raise ValueError(f"estimate {estimate.shape} and decoded {decoded.shape} must be one [H, W]")
  if table.shape != (BLOCK, BLOCK) or not np.all(table >= 1):
    raise ValueError(f"a JPEG quantization table is [8, 8] of values >= 1, got shape "
                     f"{table.shape}")
  return _project(np, estimate[None], decoded[None], table[None])[0].astype(np.float32)


def project_coefficients_jax(estimate, decoded, tables):
  """:func:`project_coefficients` in JAX, batched and differentiable (training, gdc_jax.training.train).

  estimate, decoded: [B, H, W, 1] float32; tables: [B, 8, 8]. The gradient
  passes where a coefficient is inside its cell and is 0 where it is clipped.
  """
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top  (only when training)

  return _project(jnp, estimate[..., 0], decoded[..., 0], tables)[..., None]
