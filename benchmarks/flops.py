"""Counted FLOPs of GDCNet and UNet (multiply and add count as two; elementwise ops ignored).

GDCNet. A 3×3 convolution C_in → C_out on H × W pixels costs 2·9·C_in·C_out·H·W.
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

UNet (gdc_jax.core.models.UNet, widths c_0..c_L, n = depth blocks per encoder
level, m_l = decoder_depths[l] per decoder level, n at each when empty). The input is edge-padded to H' × W', multiples of s = 2^L; level
l has P_l = H'·W' / 4^l pixels. Its convolutions:

    head        3×3, 1 → c_0            at level 0
    encoder     2n 3×3, c_l → c_l       at every level l = 0..L
    down_l      3×3 stride 2, c_{l−1} → c_l, for l = 1..L (output at level l)
    up_l        1×1, c_{l+1} → c_l, for l = 0..L−1, before the 2× up-sampling
                (at level l + 1)
    decoder     2m_l 3×3, c_l → c_l     at levels l = 0..L−1 (none at the bottom)
    output      3×3, c_0 → 1            at level 0

so, per padded input pixel (F = F_px · H'·W'),

    F_px = 36·c_0 + 36·(Σ_{l≤L} n·c_l² / 4^l + Σ_{l<L} m_l·c_l² / 4^l)
           + 18·Σ_{l≥1} c_{l−1}·c_l / 4^l + 2·Σ_{l<L} c_{l+1}·c_l / 4^{l+1}

(36·c_0: head and output; the first sum the EDSR blocks; then the stride-2
and the 1×1 convolutions). The training step is counted as for GDCNet:
F_train = 3·F − 18·c_0·H'·W' (the strided and 1×1 convolutions also cost their
forward size once for the kernel gradient and once for the input gradient).

Widths (16, 32, 48, 64, 96, 128), n = 1 (experiments/configs/unet.py):
F_px = 61 744 (30 872 multiply–adds), 0.196 = 1/5.09 of GDCNet w32 d8's
314 496; per trained pixel 184 944 against 942 912. With decoder depths
(2, 1, 2, 2, 1) (experiments/configs/unet_deep.py): F_px = 78 448, 1/4.01.
Issue 26's target is a ratio ≤ 1/4 (:func:`unet_vs_gdcnet`).
"""

from __future__ import annotations

from typing import Sequence

from gdc_jax.core import models

# GDCNet w32 d8, the shipped default of issue 26: the reference of the UNet's per-pixel target.
REFERENCE_WIDTH, REFERENCE_DEPTH = 32, 8
UNET_FLOPS_TARGET = 0.25  # UNet per pixel ≤ 1/4 of the reference (issue 26)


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


def unet_padded(height: int, width_px: int, levels: int) -> tuple[int, int]:
  """H', W': the sides rounded up to multiples of 2^levels (UNet's edge padding)."""
  stride = 2 ** levels
  return -(-height // stride) * stride, -(-width_px // stride) * stride


def unet_forward_flops(widths: Sequence[int], depth: int, height: int, width_px: int,
                       batch: int = 1, decoder_depths: Sequence[int] = ()) -> int:
  """F: FLOPs of one UNet forward pass on `batch` images of height × width_px pixels (exact).

  Counted layer by layer at each level's resolution (module doc); equals
  F_px · H'·W' per image.
  """
  widths = tuple(int(c) for c in widths)
  levels = len(widths) - 1
  decoder = models.decoder_blocks(levels, depth, decoder_depths) + (0,)  # none at the bottom
  rows, cols = unet_padded(height, width_px, levels)
  side = [(rows >> k, cols >> k) for k in range(levels + 1)]  # level k: H'/2^k × W'/2^k
  total = conv3x3_flops(1, widths[0], *side[0]) + conv3x3_flops(widths[0], 1, *side[0])
  for level, c in enumerate(widths):
    blocks = 2 * (depth + decoder[level])  # encoder and decoder
    total += blocks * conv3x3_flops(c, c, *side[level])
    if level:
      total += conv3x3_flops(widths[level - 1], c, *side[level])  # down_l, stride 2
      total += 2 * c * widths[level - 1] * side[level][0] * side[level][1]  # up_{l−1}, 1×1
  return batch * total


def unet_train_flops(widths: Sequence[int], depth: int, patch: int, batch: int,
                     decoder_depths: Sequence[int] = ()) -> int:
  """F_train = 3·F − (input gradient of the head conv), for a batch of patch² patches."""
  rows, cols = unet_padded(patch, patch, len(widths) - 1)
  forward = unet_forward_flops(widths, depth, patch, patch, batch, decoder_depths)
  return 3 * forward - batch * conv3x3_flops(1, widths[0], rows, cols)


def unet_flops_per_pixel(widths: Sequence[int], depth: int,
                         decoder_depths: Sequence[int] = ()) -> float:
  """F_px: forward FLOPs per (padded) input pixel, the closed form of the module doc."""
  c, n, levels = tuple(int(w) for w in widths), depth, len(widths) - 1
  m = models.decoder_blocks(levels, depth, decoder_depths)
  blocks = (sum(n * c[k] ** 2 / 4 ** k for k in range(levels + 1))
            + sum(m[k] * c[k] ** 2 / 4 ** k for k in range(levels)))
  down = sum(c[k - 1] * c[k] / 4 ** k for k in range(1, levels + 1))
  up = sum(c[k + 1] * c[k] / 4 ** (k + 1) for k in range(levels))
  return 36 * c[0] + 36 * blocks + 18 * down + 2 * up


def gdcnet_flops_per_pixel(width: int = REFERENCE_WIDTH, depth: int = REFERENCE_DEPTH) -> int:
  """F / (H·W) of GDCNet: 18·(2C + (2d + 1)·C²)."""
  return gdcnet_forward_flops(width, depth, 1, 1)


def unet_vs_gdcnet(widths: Sequence[int], depth: int, width: int = REFERENCE_WIDTH,
                   reference_depth: int = REFERENCE_DEPTH,
                   decoder_depths: Sequence[int] = ()) -> float:
  """UNet's forward FLOPs per pixel ÷ GDCNet's (w32 d8 by default; target ≤ UNET_FLOPS_TARGET)."""
  return (unet_flops_per_pixel(widths, depth, decoder_depths)
          / gdcnet_flops_per_pixel(width, reference_depth))


def forward_flops(config, height: int, width_px: int, batch: int = 1) -> int:
  """F of a gdc_jax.core.models.ModelConfig's network (any architecture)."""
  if config.architecture == "unet":
    return unet_forward_flops(config.widths, config.depth, height, width_px, batch,
                              config.decoder_depths)
  return gdcnet_forward_flops(config.width, config.depth, height, width_px, batch)


def flops_per_pixel(config) -> float:
  """Forward FLOPs per image pixel of a ModelConfig's network (UNet: per padded pixel, F_px)."""
  if config.architecture == "unet":
    return unet_flops_per_pixel(config.widths, config.depth, config.decoder_depths)
  return gdcnet_flops_per_pixel(config.width, config.depth)


def train_flops(config, patch: int, batch: int) -> int:
  """F_train of a ModelConfig's network for a batch of patch² patches."""
  if config.architecture == "unet":
    return unet_train_flops(config.widths, config.depth, patch, batch, config.decoder_depths)
  return gdcnet_train_flops(config.width, config.depth, patch, batch)


def matmul_flops(n: int) -> int:
  """2·n³ for an n × n by n × n product."""
  return 2 * n ** 3
