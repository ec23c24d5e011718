"""GDCNet and UNet in PyTorch: the peers the JAX models are timed against.

GDCNet: the same network as gdc_jax.core.models.GDCNet (head 1 → C, d blocks
y + conv(relu(conv(y))), body conv + global skip, output C → 1, c·tanh),
built from torch.nn.Conv2d with padding 1, which is Flax's 'SAME' for 3×3;
or as its DilatedNet (block convolutions with dilation r and padding r).

UNet: the same network as gdc_jax.core.models.UNet (its module doc): the
gray map edge-padded on the bottom and right to a multiple of 2^L
(F.pad 'replicate'), head, n blocks per level (residual scaled by
models.UNET_RESIDUAL_SCALE), stride-2 down-sampling, 1×1 conv → nearest 2×
up-sampling → + skip, times models.UNET_MERGE_SCALE → n blocks, output conv,
c·tanh, cropped. Flax's 'SAME' for a 3×3 stride-2 conv on an even side pads 0 before
and 1 after (TF's rule: the odd pixel of padding goes after), which
Conv2d(padding=...) cannot express; :func:`same_padding` gives the pads and
F.pad applies them explicitly.

Weights are copied from a Flax params tree by the module's :meth:`flax_convs`
(Flax path → Conv2d): Flax kernels are HWIO [kh, kw, C_in, C_out], torch
weights OIHW [C_out, C_in, kh, kw].

torch is optional (the `bench` extra); :func:`available` says whether it
imports, and nothing here imports it at module load.
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np


def available() -> bool:
  try:
    import torch  # noqa: F401  pylint: disable=g-import-not-at-top,unused-import
  except ImportError:
    return False
  return True


def same_padding(length: int, kernel: int, stride: int) -> tuple[int, int]:
  """(before, after) of TF/Flax 'SAME' along one axis: total max((⌈L/s⌉ − 1)·s + k − L, 0),
  before = total // 2 (so the odd pixel goes after)."""
  total = max((-(-length // stride) - 1) * stride + kernel - length, 0)
  return total // 2, total - total // 2


def _block_class():
  from torch import nn  # pylint: disable=g-import-not-at-top

  class Block(nn.Module):
    """y + scale·conv1(relu(conv0(y))), 3×3 with dilation r (Flax's ResidualBlock)."""

    def __init__(self, width, r=1, scale=1.0):
      super().__init__()
      self.conv0 = nn.Conv2d(width, width, 3, padding=r, dilation=r)
      self.conv1 = nn.Conv2d(width, width, 3, padding=r, dilation=r)
      self.scale = scale

    def forward(self, y):
      z = self.conv1(self.conv0(y).relu())
      return y + z if self.scale == 1.0 else y + self.scale * z

  return Block


def make_model(width: int = 64, depth: int = 16, bounded: bool = True,
               input_offset: float = 127.5, input_scale: float = 1.0 / 32.0,
               dilations=(), residual_bound: float = 0.5):
  """A torch.nn.Module: gray [B, 1, H, W] → residual Φ [B, 1, H, W] (GDCNet or DilatedNet).

  dilations: () for GDCNet; the block cycle of DilatedNet otherwise
  (gdc_jax.core.models.block_dilations).
  """
  import torch  # pylint: disable=g-import-not-at-top
  from torch import nn  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top

  Block = _block_class()  # pylint: disable=invalid-name

  class GDCNet(nn.Module):

    def __init__(self):
      super().__init__()
      self.head = nn.Conv2d(1, width, 3, padding=1)
      self.blocks = nn.ModuleList([Block(width, r)
                                   for r in models.block_dilations(depth, dilations)])
      self.body = nn.Conv2d(width, width, 3, padding=1)
      self.output = nn.Conv2d(width, 1, 3, padding=1)

    def forward(self, gray):
      x = (gray - input_offset) * input_scale
      y0 = self.head(x)
      y = y0
      for block in self.blocks:
        y = block(y)
      out = self.output(self.body(y) + y0)
      return residual_bound * torch.tanh(out) if bounded else out

    def flax_convs(self) -> dict:
      convs = {"head": self.head, "body": self.body, "output": self.output}
      for i, block in enumerate(self.blocks):
        convs.update({f"block{i}/conv0": block.conv0, f"block{i}/conv1": block.conv1})
      return convs

  return GDCNet()


def make_unet(widths: Sequence[int] = (16, 32, 48, 64, 96, 128), depth: int = 1,
              bounded: bool = True, input_offset: float = 127.5,
              input_scale: float = 1.0 / 32.0, residual_bound: float = 0.5,
              decoder_depths: Sequence[int] = ()):
  """A torch.nn.Module: gray [B, 1, H, W] (any H, W) → residual Φ [B, 1, H, W] (UNet)."""
  import torch  # pylint: disable=g-import-not-at-top
  from torch import nn  # pylint: disable=g-import-not-at-top
  from torch.nn import functional as F  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top

  Block = functools.partial(_block_class(), scale=models.UNET_RESIDUAL_SCALE)  # pylint: disable=invalid-name
  merge_scale = models.UNET_MERGE_SCALE
  widths = tuple(int(c) for c in widths)
  levels = len(widths) - 1
  decoder = models.decoder_blocks(levels, depth, decoder_depths)

  class UNet(nn.Module):

    def __init__(self):
      super().__init__()
      self.head = nn.Conv2d(1, widths[0], 3, padding=1)
      self.enc = nn.ModuleList([nn.ModuleList([Block(c) for _ in range(depth)]) for c in widths])
      # down[k − 1]: level k − 1 → k, unpadded: forward pads as 'SAME' does.
      self.down = nn.ModuleList([nn.Conv2d(widths[k - 1], widths[k], 3, stride=2)
                                 for k in range(1, levels + 1)])
      self.up = nn.ModuleList([nn.Conv2d(widths[k + 1], widths[k], 1) for k in range(levels)])
      self.dec = nn.ModuleList([nn.ModuleList([Block(widths[k]) for _ in range(decoder[k])])
                                for k in range(levels)])
      self.output = nn.Conv2d(widths[0], 1, 3, padding=1)

    def forward(self, gray):
      height, width = gray.shape[-2:]
      stride = 2 ** levels
      x = F.pad(gray, (0, -width % stride, 0, -height % stride), mode="replicate")
      y = self.head((x - input_offset) * input_scale)
      skips = []
      for level in range(levels + 1):
        if level:
          (top, bottom), (left, right) = (same_padding(n, 3, 2) for n in y.shape[-2:])
          y = self.down[level - 1](F.pad(y, (left, right, top, bottom)))
        for block in self.enc[level]:
          y = block(y)
        skips.append(y)
      for level in reversed(range(levels)):
        y = F.interpolate(self.up[level](y), scale_factor=2, mode="nearest") + skips[level]
        y = y * merge_scale
        for block in self.dec[level]:
          y = block(y)
      out = self.output(y)[..., :height, :width]
      return residual_bound * torch.tanh(out) if bounded else out

    def flax_convs(self) -> dict:
      """Flax path (gdc_jax.core.models.UNet's layer names) → Conv2d."""
      convs = {"head": self.head, "output": self.output}
      for level in range(levels + 1):
        for i, block in enumerate(self.enc[level]):
          convs.update({f"enc{level}_{i}/conv0": block.conv0, f"enc{level}_{i}/conv1": block.conv1})
      for level in range(levels):
        convs[f"down{level + 1}"] = self.down[level]
        convs[f"up{level}"] = self.up[level]
        for i, block in enumerate(self.dec[level]):
          convs.update({f"dec{level}_{i}/conv0": block.conv0, f"dec{level}_{i}/conv1": block.conv1})
      return convs

  return UNet()


def make_peer(config):
  """The torch peer of a gdc_jax.core.models.ModelConfig's network (untrained; see load_flax_params)."""
  common = dict(bounded=config.bounded, input_offset=config.input_offset,
                input_scale=config.input_scale, residual_bound=config.residual_bound)
  if config.architecture == "unet":
    return make_unet(config.widths, config.depth, decoder_depths=config.decoder_depths, **common)
  return make_model(config.width, config.depth, dilations=config.dilations, **common)


def load_flax_params(model, params) -> None:
  """Copies a Flax params tree into `model` (in place), conv by conv (model.flax_convs()).

  Raises:
    ValueError: the trees name different convolutions.
  """
  import torch  # pylint: disable=g-import-not-at-top

  convs = model.flax_convs()
  flax_names = {"/".join(path[:-1]) for path in _leaf_paths(params)}
  if flax_names != set(convs):
    raise ValueError(f"Flax params {sorted(flax_names ^ set(convs))} have no torch peer "
                     "or the reverse")
  with torch.no_grad():
    for name, conv in convs.items():
      leaf = params
      for key in name.split("/"):
        leaf = leaf[key]
      kernel = np.asarray(leaf["kernel"], np.float32)  # [kh, kw, C_in, C_out]
      conv.weight.copy_(torch.from_numpy(np.ascontiguousarray(kernel.transpose(3, 2, 0, 1))))
      conv.bias.copy_(torch.from_numpy(np.asarray(leaf["bias"], np.float32).copy()))


def _leaf_paths(tree, prefix=()):
  for key, value in tree.items():
    if hasattr(value, "items"):
      yield from _leaf_paths(value, prefix + (key,))
    else:
      yield prefix + (key,)


def to_channels_last(model):
  """NHWC memory format: oneDNN's fast path for 3×3 convolutions on CPU."""
  import torch  # pylint: disable=g-import-not-at-top
  return model.to(memory_format=torch.channels_last)


def apply_nhwc(model, gray_nhwc: np.ndarray) -> np.ndarray:
  """Φ of gray [B, H, W, 1] (numpy) → [B, H, W, 1] numpy, in inference mode."""
  import torch  # pylint: disable=g-import-not-at-top

  x = torch.from_numpy(np.ascontiguousarray(gray_nhwc, np.float32)).permute(0, 3, 1, 2)
  x = x.contiguous(memory_format=torch.channels_last)
  with torch.inference_mode():
    out = model(x)
  return out.permute(0, 2, 3, 1).numpy()
