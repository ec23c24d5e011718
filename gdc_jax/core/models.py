"""GDCNet: the residual network of the paper (its Fig. 2), and a dilated variant, in Flax Linen.

    x = (h_g − input_offset) · input_scale                       [B, H, W, 1]
    y0 = conv_head(x)                                            [B, H, W, C]
    y = y0; repeat d times: y = y + conv(relu(conv(y)))          (EDSR block)
    y = conv_body(y) + y0                                        global skip
    Φ = c·tanh(conv_out(y))     (bounded, c = residual_bound)   or   conv_out(y)   (unbounded)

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

Residual bound c: 0.5 for rounding (the paper's bounded model: |h_o − h_g| ≤
0.5, so round(ĥ) == h_g); a wider bound for inputs whose error is not a
rounding residual, such as decoded JPEG (gdc_jax.core.jpeg.JPEG_RESIDUAL_BOUND and
why). A model.json without the field loads with c = 0.5.

The output convolution starts at zero (kernel and bias), so an untrained
model returns Φ = 0, i.e. the 8-bit input itself, and 0.5·tanh starts in its
linear range rather than near saturation.

Parameter count of the default (d = 16, width 64): 1,219,841
  head 1→64: 640; 16 blocks × 2 × (9·64·64 + 64) = 1,181,696;
  body 64→64: 36,928; output 64→1: 577.

DilatedNet (architecture 'dilated'): GDCNet with both 3×3 convolutions of
block i dilated by r_i = dilations[i mod len(dilations)] (taps r_i pixels
apart, 'SAME' zero padding of r_i). Same head, body, global skip, bound,
parameters and FLOPs as GDCNet of the same width and depth; only the reach
of a block grows, from 2 to 2·r_i pixels:

    radius = 3 + 2·Σ_i r_i          receptive field = 2·radius + 1

(GDCNet is the case r_i = 1: 4d + 7.) w32 d8 with dilations (1, 2, 4, 8):
127 × 127 pixels instead of GDCNet's 39 × 39, at the same FLOPs. XLA's CPU
convolutions run dilated taps somewhat slower (restore of w32 d8 on the
2-core CPU, interleaved calls: 1.15× GDCNet's time at 256², 1.26× at
1024², minima; benchmarks.run --architectures). Both networks are
translation-equivariant convolutions with zero padding at every layer, so
gdc_jax.restoration.inference tiles both exactly with a halo of `radius` (63 px for the
w32 d8 above, 19 for GDCNet: more overlap on images larger than a tile).

Architectures are selected by :class:`ModelConfig`'s ``architecture``
(``ARCHITECTURES``); a model.json written before the field existed loads as
'gdcnet'.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

RESIDUAL_BOUND = 0.5
ARCHITECTURES = ("gdcnet", "dilated")


def block_dilations(depth: int, dilations: Sequence[int] = ()) -> tuple[int, ...]:
  """Dilation of each of the d blocks: dilations cycled over depth, all 1 when empty."""
  cycle = tuple(dilations) or (1,)
  return tuple(int(cycle[i % len(cycle)]) for i in range(depth))


def dependency_radius(depth: int, dilations: Sequence[int] = ()) -> int:
  """Pixels an output depends on in each direction: 3 + 2·Σ_i r_i (head, body, output: 1 each)."""
  return 3 + 2 * sum(block_dilations(depth, dilations))


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """The fields of a config that define the network (recorded in model.json, checked on restore).

  architecture: 'gdcnet' (the paper's) or 'dilated' (:class:`DilatedNet`);
    the default, so a model.json without the field is a GDCNet.
  dilations: DilatedNet's cycle of block dilations (positive ints, a list
    from JSON becomes a tuple); stored as () for 'gdcnet', whose blocks are
    undilated, so two configs are equal exactly when their networks are.
  residual_bound: c of Φ = c·tanh(·) (gray levels, > 0); 0.5, the default,
    for rounding, so a model.json without the field is today's model.
  """

  width: int = 64
  depth: int = 16
  bounded: bool = True
  input_offset: float = 127.5
  input_scale: float = 1.0 / 32.0
  architecture: str = "gdcnet"
  dilations: tuple[int, ...] = ()
  residual_bound: float = RESIDUAL_BOUND

  def __post_init__(self):
    if self.architecture not in ARCHITECTURES:
      raise ValueError(f"model config: architecture {self.architecture!r} is not one of "
                       f"{ARCHITECTURES}")
    if int(self.width) < 1 or int(self.depth) < 1:
      raise ValueError(f"model config: width {self.width} and depth {self.depth} must be >= 1")
    dilations = tuple(int(r) for r in self.dilations) if self.architecture == "dilated" else ()
    if self.architecture == "dilated" and (not dilations or min(dilations) < 1):
      raise ValueError(f"model config: architecture 'dilated' needs positive dilations, "
                       f"got {self.dilations!r}")
    object.__setattr__(self, "dilations", dilations)
    if not float(self.residual_bound) > 0.0:
      raise ValueError(f"model config: residual_bound must be > 0, got {self.residual_bound!r}")
    object.__setattr__(self, "residual_bound", float(self.residual_bound))

  @classmethod
  def from_config(cls, config) -> "ModelConfig":
    """From an ml_collections ConfigDict (or mapping) that has every field (others ignored).

    residual_bound may be absent (configs written before it): its field's default.
    """
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [name for name in names if name not in config and name not in _OPTIONAL_FIELDS]
    if missing:
      raise ValueError(f"config lacks the model field(s) {missing} "
                       "(experiments/configs/default.py defines them all)")
    return cls(**{name: config[name] for name in names if name in config})

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @property
  def radius(self) -> int:
    """Dependency radius of an output pixel (pixels): 3 + 2·Σ_i r_i."""
    return dependency_radius(self.depth, self.dilations)


# Fields a config may lack (written before they existed): they take ModelConfig's default.
_OPTIONAL_FIELDS = ("residual_bound",)
# The network's defaults, read by GDCNet's fields (ModelConfig's fields are the one place).
_DEFAULT = ModelConfig()


class ResidualBlock(nn.Module):
  """y + conv(relu(conv(y))), EDSR-style, no batch norm; 3×3 taps `dilation` pixels apart."""

  width: int
  dilation: int = 1
  dtype: jnp.dtype = jnp.float32

  @nn.compact
  def __call__(self, y):
    conv = lambda name: nn.Conv(self.width, (3, 3), padding="SAME",
                                kernel_dilation=(self.dilation,) * 2, dtype=self.dtype, name=name)
    z = conv("conv0")(y)
    z = nn.relu(z)
    z = conv("conv1")(z)
    return y + z


class GDCNet(nn.Module):
  """Φ(h_g): predicts the rounding residual from the 8-bit height map.

  Attributes:
    width: channels of every hidden convolution (64 by default; our choice).
    depth: number of residual blocks d (16 in the paper).
    bounded: c·tanh output in [−c, c] (the paper's normal-loss model, c = 0.5);
      False for the unbounded height/Laplacian/gradient ablations.
    residual_bound: c, in gray levels (0.5: rounding; wider for JPEG).
    input_offset, input_scale: x = (h_g − offset) · scale (see module doc).
    dtype: computation dtype (parameters stay float32).
  """

  width: int = _DEFAULT.width
  depth: int = _DEFAULT.depth
  bounded: bool = _DEFAULT.bounded
  input_offset: float = _DEFAULT.input_offset
  input_scale: float = _DEFAULT.input_scale
  residual_bound: float = _DEFAULT.residual_bound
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
    for i, dilation in enumerate(self.block_dilations()):
      y = ResidualBlock(self.width, dilation, dtype=self.dtype, name=f"block{i}")(y)
    y = conv("body")(y) + y0
    out = conv("output", features=1, kernel_init=nn.initializers.zeros,
               bias_init=nn.initializers.zeros)(y)
    out = out.astype(jnp.float32)
    if self.bounded:
      out = self.residual_bound * jnp.tanh(out)
    return out

  def block_dilations(self) -> tuple[int, ...]:
    return block_dilations(self.depth)


class DilatedNet(GDCNet):
  """GDCNet whose block i convolves with dilation dilations[i mod len] (module doc).

  Attributes (beyond GDCNet's):
    dilations: the cycle of block dilations, e.g. (1, 2, 4, 8).
  """

  dilations: Sequence[int] = (1, 2, 4, 8)

  def block_dilations(self) -> tuple[int, ...]:
    return block_dilations(self.depth, self.dilations)


def receptive_field(config: ModelConfig) -> int:
  """Side of the receptive field in pixels: 2·radius + 1 (4d + 7 for GDCNet)."""
  return 2 * config.radius + 1


def make_model(config, dtype=jnp.float32) -> GDCNet:
  """The network of a ModelConfig (or of a ConfigDict/mapping with its fields)."""
  cfg = config if isinstance(config, ModelConfig) else ModelConfig.from_config(config)
  common = dict(width=cfg.width, depth=cfg.depth, bounded=cfg.bounded,
                input_offset=cfg.input_offset, input_scale=cfg.input_scale,
                residual_bound=cfg.residual_bound, dtype=dtype)
  if cfg.architecture == "dilated":
    return DilatedNet(dilations=cfg.dilations, **common)
  return GDCNet(**common)


def init_params(model: nn.Module, rng: jax.Array, patch: int = 32):
  """Initial parameters (the 'params' collection) for a model."""
  return model.init(rng, jnp.zeros((1, patch, patch, 1), jnp.float32))["params"]


def count_params(params) -> int:
  return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))


def rebound_params(params, old_bound: float, new_bound: float):
  """Params of a bounded model for the residual bound new_bound instead of old_bound.

  The output convolution (kernel and bias) is scaled by old/new, so that
  new·tanh(old/new · z) ≈ old·tanh(z) wherever tanh is near linear: the
  network starts from the function it had (the JPEG model's fine-tuning
  start from the rounding weights, experiments/configs/jpeg.py).
  """
  ratio = float(old_bound) / float(new_bound)
  return {**params, "output": jax.tree_util.tree_map(lambda x: x * ratio, params["output"])}
