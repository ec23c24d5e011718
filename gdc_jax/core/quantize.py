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
import jax.numpy as jnp


def max_level(bits: int = 8) -> int:
  """Largest gray level of a b-bit image: 2^b − 1."""
  if bits < 1:
    raise ValueError(f"bits must be >= 1, got {bits}")
  return 2**bits - 1


def quantize(height_gray, bits: int = 8):
  """h_g = clip(round(h_o), 0, 2^b − 1), same array type and float dtype as input."""
  xp = jnp if isinstance(height_gray, jnp.ndarray) else np
  return xp.clip(xp.round(height_gray), 0, max_level(bits))


def to_uint(height_gray, bits: int = 8) -> np.ndarray:
  """Quantizes and casts to uint8 (bits <= 8) or uint16 (bits <= 16)."""
  dtype = np.uint8 if bits <= 8 else np.uint16
  return np.asarray(quantize(np.asarray(height_gray, np.float64), bits)).astype(dtype)


def to_bits_scale(height_gray, bits: int):
  """h·(2^b − 1)/255: 8-bit-scale gray levels (0..255 = full scale) in units of the b-bit step."""
  return height_gray * (max_level(bits) / max_level(8))


def from_bits_scale(height_levels, bits: int):
  """h_b·255/(2^b − 1): b-bit levels back in 8-bit-scale gray levels (inverse of to_bits_scale)."""
  return height_levels * (max_level(8) / max_level(bits))


def quantize_bits(height_gray, bits: int):
  """The b-bit image of a surface in 8-bit-scale gray levels: quantize(h·(2^b − 1)/255, b).

  Returns b-bit levels 0..2^b − 1 (float, same array type); the truth to
  compare a restore with is to_bits_scale(height_gray, bits). bits = 8 is
  quantize(height_gray).
  """
  return quantize(to_bits_scale(height_gray, bits), bits)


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
