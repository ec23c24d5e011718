"""GDCNet: the residual network of the paper (its Fig. 2), in Flax Linen.

    x = (h_g − input_offset) · input_scale                       [B, H, W, 1]
    y0 = conv_head(x)                                            [B, H, W, C]
    y = y0; repeat d times: y = y + conv(relu(conv(y)))          (EDSR block)
    y = conv_body(y) + y0                                        global skip
    Φ = 0.5·tanh(conv_out(y))   (bounded)   or   conv_out(y)   (unbounded)

All convolutions are 3×3, stride 1, 'SAME' zero padding, no pooling and no
batch norm. The restored height is ĥ = h_g + Φ(h_g).

Input normalization: gray levels are shifted by ``input_offset`` (127.5, the
middle of the 8-bit range) and multiplied by ``input_scale`` (1/32), so the
range [0, 255] maps to [−3.98, 3.98] and one quantization step is 1/32 of the
input unit. The map is pointwise (no per-image statistics), so tiled and
whole-image inference agree. Heights are in gray levels, so the network sees
absolute slopes in levels per pixel, as the losses do.

Width: the paper does not state its channel count; 64 (EDSR's baseline
width) is our choice. Depth d = 16 as in the paper.

Receptive field: the network has 2d + 3 convolutions of 3×3, so an output
pixel depends on a (4d + 7) × (4d + 7) window of the input: 71 × 71 for
d = 16 (measured from the support of the input gradient in
tests/test_models.py). The paper writes (2d + 2) × (2d + 2), which counts one
convolution per block.

The output convolution starts at zero (kernel and bias), so an untrained
model returns Φ = 0, i.e. the 8-bit input itself, and 0.5·tanh starts in its
linear range rather than near saturation.

Parameter count of the default (d = 16, width 64): 1,219,841
  head 1→64: 640; 16 blocks × 2 × (9·64·64 + 64) = 1,181,696;
  body 64→64: 36,928; output 64→1: 577.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

RESIDUAL_BOUND = 0.5


def receptive_field(depth: int) -> int:
  """Side of the receptive field in pixels: 2·(2d + 3) + 1 = 4d + 7."""
  return 4 * depth + 7


class ResidualBlock(nn.Module):
  """y + conv(relu(conv(y))), EDSR-style, no batch norm."""

  width: int
  dtype: jnp.dtype = jnp.float32

  @nn.compact
  def __call__(self, y):
    conv = lambda name: nn.Conv(self.width, (3, 3), padding="SAME", dtype=self.dtype, name=name)
    z = conv("conv0")(y)
    z = nn.relu(z)
    z = conv("conv1")(z)
    return y + z


class GDCNet(nn.Module):
  """Φ(h_g): predicts the rounding residual from the 8-bit height map.

  Attributes:
    width: channels of every hidden convolution (64 by default; our choice).
    depth: number of residual blocks d (16 in the paper).
    bounded: 0.5·tanh output in [−0.5, 0.5] (the paper's normal-loss model);
      False for the unbounded height/Laplacian/gradient ablations.
    input_offset, input_scale: x = (h_g − offset) · scale (see module doc).
    dtype: computation dtype (parameters stay float32).
  """

  width: int = 64
  depth: int = 16
  bounded: bool = True
  input_offset: float = 127.5
  input_scale: float = 1.0 / 32.0
  dtype: jnp.dtype = jnp.float32

  @nn.compact
  def __call__(self, gray):
    """gray: [B, H, W, 1] gray levels (float) → residual Φ [B, H, W, 1] float32."""
    if gray.ndim != 4 or gray.shape[-1] != 1:
      raise ValueError(f"GDCNet expects [B, H, W, 1] input, got shape {gray.shape}")
    x = (gray.astype(jnp.float32) - self.input_offset) * self.input_scale
    x = x.astype(self.dtype)
    conv = lambda name, features=self.width, **kw: nn.Conv(
        features, (3, 3), padding="SAME", dtype=self.dtype, name=name, **kw)
    y0 = conv("head")(x)
    y = y0
    for i in range(self.depth):
      y = ResidualBlock(self.width, dtype=self.dtype, name=f"block{i}")(y)
    y = conv("body")(y) + y0
    out = conv("output", features=1, kernel_init=nn.initializers.zeros,
               bias_init=nn.initializers.zeros)(y)
    out = out.astype(jnp.float32)
    if self.bounded:
      out = RESIDUAL_BOUND * jnp.tanh(out)
    return out


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """The fields of a config that define the architecture (checked on restore)."""

  width: int = 64
  depth: int = 16
  bounded: bool = True
  input_offset: float = 127.5
  input_scale: float = 1.0 / 32.0

  @classmethod
  def from_config(cls, config) -> "ModelConfig":
    """From an ml_collections ConfigDict (or mapping) with these fields, others ignored."""
    get = config.get if hasattr(config, "get") else lambda k, d: getattr(config, k, d)
    fields = {f.name: get(f.name, f.default) for f in dataclasses.fields(cls)}
    return cls(**fields)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def make_model(config, dtype=jnp.float32) -> GDCNet:
  """GDCNet from a ModelConfig, a ConfigDict or a mapping with width/depth/bounded."""
  cfg = config if isinstance(config, ModelConfig) else ModelConfig.from_config(config)
  return GDCNet(width=cfg.width, depth=cfg.depth, bounded=cfg.bounded,
                input_offset=cfg.input_offset, input_scale=cfg.input_scale, dtype=dtype)


def init_params(model: GDCNet, rng: jax.Array, patch: int = 32):
  """Initial parameters (the 'params' collection) for a model."""
  return model.init(rng, jnp.zeros((1, patch, patch, 1), jnp.float32))["params"]


def count_params(params) -> int:
  return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))
