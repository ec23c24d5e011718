"""GDCNet in PyTorch: the peer the JAX model is timed against.

The same network as gdc_jax.core.models.GDCNet (head 1 → C, d blocks
y + conv(relu(conv(y))), body conv + global skip, output C → 1, 0.5·tanh),
built from torch.nn.Conv2d with padding 1, which is Flax's 'SAME' for 3×3;
or as its DilatedNet (block convolutions with dilation r and padding r).
Weights are copied from a Flax params tree: Flax kernels are HWIO
[3, 3, C_in, C_out], torch weights OIHW [C_out, C_in, 3, 3].

torch is optional (the `bench` extra); :func:`available` says whether it
imports, and nothing here imports it at module load.
"""

from __future__ import annotations

import numpy as np


def available() -> bool:
  try:
    import torch  # noqa: F401  pylint: disable=g-import-not-at-top,unused-import
  except ImportError:
    return False
  return True


def make_model(width: int = 64, depth: int = 16, bounded: bool = True,
               input_offset: float = 127.5, input_scale: float = 1.0 / 32.0,
               dilations=()):
  """A torch.nn.Module: gray [B, 1, H, W] → residual Φ [B, 1, H, W].

  dilations: () for GDCNet; the block cycle of DilatedNet otherwise
  (gdc_jax.core.models.block_dilations).
  """
  import torch  # pylint: disable=g-import-not-at-top
  from torch import nn  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top

  def conv(c_in, c_out, r=1):
    return nn.Conv2d(c_in, c_out, 3, padding=r, dilation=r)

  class Block(nn.Module):

    def __init__(self, r):
      super().__init__()
      self.conv0, self.conv1 = conv(width, width, r), conv(width, width, r)

    def forward(self, y):
      return y + self.conv1(torch.relu(self.conv0(y)))

  class GDCNet(nn.Module):

    def __init__(self):
      super().__init__()
      self.head = conv(1, width)
      self.blocks = nn.ModuleList([Block(r) for r in models.block_dilations(depth, dilations)])
      self.body = conv(width, width)
      self.output = conv(width, 1)

    def forward(self, gray):
      x = (gray - input_offset) * input_scale
      y0 = self.head(x)
      y = y0
      for block in self.blocks:
        y = block(y)
      out = self.output(self.body(y) + y0)
      return 0.5 * torch.tanh(out) if bounded else out

  return GDCNet()


def _conv_names(depth: int) -> list[str]:
  return (["head"] + [f"block{i}/conv{j}" for i in range(depth) for j in (0, 1)]
          + ["body", "output"])


def load_flax_params(model, params, depth: int) -> None:
  """Copies a Flax GDCNet params tree into `model` (in place)."""
  import torch  # pylint: disable=g-import-not-at-top

  torch_convs = [model.head] + [getattr(b, f"conv{j}") for b in model.blocks for j in (0, 1)]
  torch_convs += [model.body, model.output]
  with torch.no_grad():
    for name, conv in zip(_conv_names(depth), torch_convs):
      leaf = params
      for key in name.split("/"):
        leaf = leaf[key]
      kernel = np.asarray(leaf["kernel"], np.float32)  # [3, 3, C_in, C_out]
      conv.weight.copy_(torch.from_numpy(np.ascontiguousarray(kernel.transpose(3, 2, 0, 1))))
      conv.bias.copy_(torch.from_numpy(np.asarray(leaf["bias"], np.float32).copy()))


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
