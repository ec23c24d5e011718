"""Quantization of heights expressed in gray levels.

A height map h_o in gray levels (float, 0..2^b − 1) is stored as the b-bit
image h_g = clip(round(h_o), 0, 2^b − 1). The rounding residual
r = h_o − h_g lies in [−0.5, 0.5] wherever h_o is inside the range; GDCNet
predicts it (paper, Eq. 1–2): ĥ = h_g + Φ(h_g).

Rounding is half-to-even (numpy/jax `round`); any rule is fine as long as
`quantize` and `is_consistent` agree, which they do.

Any bit depth b (1..16). The problem is scale-invariant: quantizing h with
step q is quantizing h/q with step 1. So heights are kept in units of the
step, the b-bit levels 0..2^b − 1, throughout (restore, the consistency
clip, metrics), and a surface given in 8-bit-scale gray levels h (0..255 =
full scale) has b-bit levels h·(2^b − 1)/255 (:func:`to_bits_scale`);
:func:`quantize_bits` is the b-bit degradation of such a surface.
"""

from __future__ import annotations

import numpy as np


def max_level(bits: int = 8) -> int:
  """Largest gray level of a b-bit image: 2^b − 1."""
  if bits < 1:
    raise ValueError(f"bits must be >= 1, got {bits}")
  return 2**bits - 1


# 2^8 − 1 as a float: the 8-bit full scale in gray levels, the library's unit (255 = 1 of
# full scale; a 16-bit container's 65535 is 255·257).
MAX_LEVEL_8BIT = float(max_level(8))


def quantize(height_gray, bits: int = 8):
  """h_g = clip(round(h_o), 0, 2^b − 1), same array type and float dtype as input."""
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top  (start-up time: files import us)

  xp = jnp if isinstance(height_gray, jnp.ndarray) else np
  return xp.clip(xp.round(height_gray), 0, max_level(bits))


def to_uint(height_gray, bits: int = 8) -> np.ndarray:
  """Quantizes and casts to uint8 (bits <= 8) or uint16 (bits <= 16)."""
  dtype = np.uint8 if bits <= 8 else np.uint16
  return np.asarray(quantize(np.asarray(height_gray, np.float64), bits)).astype(dtype)


def to_bits_scale(height_gray, bits: int):
  """h·(2^b − 1)/255: 8-bit-scale gray levels (0..255 = full scale) in units of the b-bit step."""
  return height_gray * (max_level(bits) / MAX_LEVEL_8BIT)


def from_bits_scale(height_levels, bits: int):
  """h_b·255/(2^b − 1): b-bit levels back in 8-bit-scale gray levels (inverse of to_bits_scale)."""
  return height_levels * (MAX_LEVEL_8BIT / max_level(bits))


def quantize_bits(height_gray, bits: int):
  """The b-bit image of a surface in 8-bit-scale gray levels: quantize(h·(2^b − 1)/255, b).

  Returns b-bit levels 0..2^b − 1 (float, same array type); the truth to
  compare a restore with is to_bits_scale(height_gray, bits). bits = 8 is
  quantize(height_gray).
  """
  return quantize(to_bits_scale(height_gray, bits), bits)


def window_offset(window: np.ndarray) -> float:
  """The whole number of levels subtracted from a window before the network.

  0 when the window lies in [0, 255] (every 8-bit input: bit-for-bit the
  network input of the 8-bit model), else round(centre − 127.5) with centre
  the middle of the window's range, which brings it where the 8-bit model was
  trained. Used by restore (gdc_jax.restoration.inference, module doc "Bit
  depth") and by training's deep-bit patches (gdc_jax.training.data), so both
  shift alike.
  """
  low, high = float(window.min()), float(window.max())
  if low >= 0.0 and high <= MAX_LEVEL_8BIT:
    return 0.0
  return float(np.round(0.5 * (low + high) - 0.5 * MAX_LEVEL_8BIT))


def residual(height_gray, bits: int = 8):
  """r = h_o − quantize(h_o); in [−0.5, 0.5] for h_o inside [0, 2^b − 1]."""
  return height_gray - quantize(height_gray, bits)


def is_consistent(restored_gray, gray, bits: int = 8, mask=None) -> bool:
  """The consistency check round(ĥ) == h_g (on `mask` if given).

  A restored height that re-quantizes to its input is a valid explanation of
  the 8-bit image; the bounded GDCNet guarantees it up to the tie at ±0.5.
  """
  same = np.asarray(quantize(np.asarray(restored_gray, np.float64), bits)) == np.asarray(gray)
  if mask is not None:
    same = same | ~np.asarray(mask, bool)
  return bool(np.all(same))
