"""Counted FLOPs of GDCNet (multiply and add count as two; elementwise ops ignored).

A 3×3 convolution C_in → C_out on H × W pixels costs 2·9·C_in·C_out·H·W.
GDCNet of width C and depth d has one head conv 1 → C, 2d + 1 convs C → C
(two per block, plus the body conv) and one output conv C → 1:

    F(H, W) = 18·H·W·(C + (2d + 1)·C² + C)

A training step costs the forward pass, the kernel gradients (one
convolution-sized product per conv, F again) and the input gradients of every
conv but the head (its input, the gray map, is not differentiated):

    F_train = 3·F − 18·H·W·C   per image.

The dilated architecture (gdc_jax.core.models.DilatedNet) has the same
convolutions with their taps spread apart, so the same counts hold for it
(XLA may skip a few more taps that fall on the zero padding).
"""

from __future__ import annotations


def conv3x3_flops(c_in: int, c_out: int, height: int, width: int) -> int:
  """2·9·C_in·C_out·H·W."""
  return 2 * 9 * c_in * c_out * height * width


def gdcnet_forward_flops(width: int, depth: int, height: int, width_px: int, batch: int = 1) -> int:
  """F: FLOPs of one forward pass on `batch` images of height × width_px pixels."""
  per_image = (conv3x3_flops(1, width, height, width_px)
               + (2 * depth + 1) * conv3x3_flops(width, width, height, width_px)
               + conv3x3_flops(width, 1, height, width_px))
  return batch * per_image


def gdcnet_train_flops(width: int, depth: int, patch: int, batch: int) -> int:
  """F_train = 3·F − (input gradient of the head conv), for a batch of patch² patches."""
  forward = gdcnet_forward_flops(width, depth, patch, patch, batch)
  return 3 * forward - batch * conv3x3_flops(1, width, patch, patch)


def matmul_flops(n: int) -> int:
  """2·n³ for an n × n by n × n product."""
  return 2 * n ** 3
