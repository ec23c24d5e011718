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

UNet (architecture 'unet', issue 26): a multi-scale encoder–decoder that
spends most of its FLOPs below full resolution. Levels l = 0..L have widths
c_l (``widths``, L = len(widths) − 1 down-samplings by 2, stride s = 2^L):

    x padded (edge) on the bottom and right to a multiple of s      [B, H', W', 1]
    y = conv_head(x)                                          level 0, c_0
    encoder, l = 0..L:  (l > 0) y = conv3×3 stride 2 (c_{l−1} → c_l)
                        y = n EDSR blocks at c_l;   e_l = y
    decoder, l = L−1..0: y = up2(conv1×1 (c_{l+1} → c_l)(y)) + e_l   (nearest up-sampling)
                        y = m_l EDSR blocks at c_l
    Φ = c·tanh(conv_out(y)) cropped to H × W

(n = ``depth`` blocks per encoder level; m_l = ``decoder_depths[l]``, or n at
every level when ``decoder_depths`` is empty.)

The skips add (no concatenation), so a decoder level costs what its encoder
level costs. Counted multiply–adds per input pixel (benchmarks/flops.py):

    MAC/px = 9·c_0 (head) + 9·c_0 (output) + Σ_l (n + m_l)·2·9·c_l² / 4^l
             + Σ_{l≥1} 9·c_{l−1}·c_l / 4^l + Σ_{l<L} c_{l+1}·c_l / 4^(l+1)

with m_L = 0 (no decoder at the bottom). widths (16, 32, 48, 64, 96, 128),
n = 1: 30,872 MAC/px, 1/5.09 of GDCNet w32 d8 (157,248); with decoder
depths (2, 1, 2, 2, 1), 39,224 MAC/px (1/4.01, 557 px). Its dependency radius, computed exactly by
:func:`unet_radius` (interval propagation through every layer, worst case
over the s positions of a pixel in the down-sampling grid), is 252 px: a
505-px receptive field against GDCNet w32 d8's 39.

Scales. Without normalization the sums of a U-Net grow level by level (at
init the decoder's level-0 activations had 17× the head's standard deviation,
and Adam's first steps on the output conv then saturated tanh on every pixel
at lr 1e-3). Each block's branch is scaled by UNET_RESIDUAL_SCALE (EDSR's
residual scaling) and each skip sum by 1/√2, which keeps the activations
near the head's (std 2.5–3.8 on val reliefs at init). They are constants of
the architecture, not config fields.

Tiling. The network is equivariant to shifts by multiples of s only (its
stride-2 grids), and its own edge padding depends on the image's extent, so
gdc_jax.restoration.inference pads the image to a multiple of s first and
places windows at multiples of s with a halo of the radius rounded up to s
(:attr:`ModelConfig.stride`); windows then read exactly what the
whole-image network reads.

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
import numpy as np

RESIDUAL_BOUND = 0.5
# UNet's scales that keep its activations near the head's (module doc, "Scales"): the EDSR
# residual scaling of each block, and 1/√2 on each skip sum (two signals of equal variance).
# Part of the architecture: a change would change every trained UNet.
UNET_RESIDUAL_SCALE = 0.2
UNET_MERGE_SCALE = 0.5 ** 0.5
ARCHITECTURES = ("gdcnet", "dilated", "unet")


def block_dilations(depth: int, dilations: Sequence[int] = ()) -> tuple[int, ...]:
  """Dilation of each of the d blocks: dilations cycled over depth, all 1 when empty."""
  cycle = tuple(dilations) or (1,)
  return tuple(int(cycle[i % len(cycle)]) for i in range(depth))


def dependency_radius(depth: int, dilations: Sequence[int] = ()) -> int:
  """Pixels an output depends on in each direction: 3 + 2·Σ_i r_i (head, body, output: 1 each)."""
  return 3 + 2 * sum(block_dilations(depth, dilations))


def decoder_blocks(levels: int, depth: int, decoder_depths: Sequence[int] = ()) -> tuple[int, ...]:
  """m_0..m_{L−1}, the UNet's EDSR blocks per decoder level: decoder_depths, or depth at each."""
  return tuple(int(m) for m in decoder_depths) or (int(depth),) * levels


def unet_radius(levels: int, depth: int, decoder_depths: Sequence[int] = ()) -> int:
  """Exact dependency radius (pixels) of a UNet with `levels` down-samplings and n = depth.

  decoder_depths: m_l, the decoder's blocks per level l = 0..L−1 (empty: n at every level).

  Each activation's support is an interval [lo, hi] of input pixels,
  propagated through the layers of the module doc along one axis (a 3×3
  conv: the hull over i−1..i+1; stride 2 'SAME', which pads after: 2j..2j+2;
  nearest up-sampling: i // 2; a sum: the hull of both). The radius is
  the largest distance from an output pixel to its support, over output
  pixels far from the borders (every position in the stride-s grid).
  """
  stride = 2 ** levels
  decoder = decoder_blocks(levels, depth, decoder_depths)
  n = stride * (8 + 2 * (levels + depth + max(decoder, default=0) + 4))  # centre sees no border
  index = np.arange(n)
  lo, hi = index.copy(), index.copy()

  def conv(lo, hi):
    pad_lo = np.concatenate([lo[:1], lo, lo[-1:]])
    pad_hi = np.concatenate([hi[:1], hi, hi[-1:]])
    return (np.minimum(np.minimum(pad_lo[:-2], pad_lo[1:-1]), pad_lo[2:]),
            np.maximum(np.maximum(pad_hi[:-2], pad_hi[1:-1]), pad_hi[2:]))

  def blocks(lo, hi, count=depth):
    for _ in range(count):
      clo, chi = conv(*conv(lo, hi))
      lo, hi = np.minimum(lo, clo), np.maximum(hi, chi)
    return lo, hi

  lo, hi = conv(lo, hi)  # head
  skips = []
  for level in range(levels + 1):
    if level:
      pad_lo, pad_hi = np.concatenate([lo, lo[-1:]]), np.concatenate([hi, hi[-1:]])
      lo = np.minimum(np.minimum(pad_lo[0:-1:2], pad_lo[1::2]), pad_lo[2::2])
      hi = np.maximum(np.maximum(pad_hi[0:-1:2], pad_hi[1::2]), pad_hi[2::2])
    lo, hi = blocks(lo, hi)
    skips.append((lo, hi))
  for level in reversed(range(levels)):
    up_lo, up_hi = np.repeat(lo, 2), np.repeat(hi, 2)
    lo, hi = np.minimum(up_lo, skips[level][0]), np.maximum(up_hi, skips[level][1])
    lo, hi = blocks(lo, hi, decoder[level])
  lo, hi = conv(lo, hi)  # output
  centre = slice(n // 2 - stride, n // 2 + stride)
  return int(max(np.max(index[centre] - lo[centre]), np.max(hi[centre] - index[centre])))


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
  widths: UNet's channels per level, c_0..c_L (L = len − 1 down-samplings);
    width must equal c_0 and depth is its blocks per encoder level; stored
    as () for the other architectures (a model.json without it: ()).
  decoder_depths: UNet's blocks per decoder level, m_0..m_{L−1} (each ≥ 1);
    () means depth at every level, and a tuple of all depth is stored as (),
    so that equal networks have equal configs; () for the other architectures.
  """

  width: int = 64
  depth: int = 16
  bounded: bool = True
  input_offset: float = 127.5
  input_scale: float = 1.0 / 32.0
  architecture: str = "gdcnet"
  dilations: tuple[int, ...] = ()
  residual_bound: float = RESIDUAL_BOUND
  widths: tuple[int, ...] = ()
  decoder_depths: tuple[int, ...] = ()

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
    widths = tuple(int(c) for c in self.widths) if self.architecture == "unet" else ()
    if self.architecture == "unet":
      if len(widths) < 2 or min(widths) < 1:
        raise ValueError(f"model config: architecture 'unet' needs widths of at least two "
                         f"positive levels, got {self.widths!r}")
      if int(self.width) != widths[0]:
        raise ValueError(f"model config: width {self.width} must equal widths[0] = {widths[0]} "
                         "for architecture 'unet'")
    object.__setattr__(self, "widths", widths)
    decoder = tuple(int(m) for m in self.decoder_depths) if self.architecture == "unet" else ()
    if decoder and (len(decoder) != len(widths) - 1 or min(decoder) < 1):
      raise ValueError(f"model config: decoder_depths {self.decoder_depths!r} must hold "
                       f"{len(widths) - 1} counts >= 1, one per decoder level of widths "
                       f"{widths}")
    object.__setattr__(self, "decoder_depths",
                       () if decoder == (int(self.depth),) * len(decoder) else decoder)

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
    """The fields as a plain dict (JSON-ready: the model folder's config.json)."""
    return dataclasses.asdict(self)

  @property
  def radius(self) -> int:
    """Dependency radius of an output pixel (pixels): 3 + 2·Σ_i r_i, or :func:`unet_radius`."""
    if self.architecture == "unet":
      return unet_radius(len(self.widths) - 1, self.depth, self.decoder_depths)
    return dependency_radius(self.depth, self.dilations)

  @property
  def stride(self) -> int:
    """Shift (pixels) the network is equivariant to: 2^L for UNet, 1 for the flat nets."""
    return 2 ** (len(self.widths) - 1) if self.architecture == "unet" else 1


# Fields a config may lack (written before they existed): they take ModelConfig's default.
_OPTIONAL_FIELDS = ("residual_bound", "widths", "decoder_depths")
# The network's defaults, read by GDCNet's fields (ModelConfig's fields are the one place).
_DEFAULT = ModelConfig()


class ResidualBlock(nn.Module):
  """y + conv(relu(conv(y))), EDSR-style, no batch norm; 3×3 taps `dilation` pixels apart."""

  width: int
  dilation: int = 1
  residual_scale: float = 1.0
  dtype: jnp.dtype = jnp.float32

  @nn.compact
  def __call__(self, y):
    conv = lambda name: nn.Conv(self.width, (3, 3), padding="SAME",
                                kernel_dilation=(self.dilation,) * 2, dtype=self.dtype, name=name)
    z = conv("conv0")(y)
    z = nn.relu(z)
    z = conv("conv1")(z)
    return y + z if self.residual_scale == 1.0 else y + self.residual_scale * z


class HeightNet(nn.Module):
  """What every architecture shares: the input normalization and the bounded output.

      x = (h_g − input_offset) · input_scale          Φ = c·tanh(z) (bounded) or z

  Attributes:
    bounded: c·tanh output in [−c, c] (the paper's normal-loss model, c = 0.5);
      False for the unbounded height/Laplacian/gradient ablations.
    residual_bound: c, in gray levels (0.5: rounding; wider for JPEG).
    input_offset, input_scale: x = (h_g − offset) · scale (see module doc).
    dtype: computation dtype (parameters stay float32).
  """

  bounded: bool = _DEFAULT.bounded
  input_offset: float = _DEFAULT.input_offset
  input_scale: float = _DEFAULT.input_scale
  residual_bound: float = _DEFAULT.residual_bound
  dtype: jnp.dtype = jnp.float32

  def normalized(self, gray):
    """gray [B, H, W, 1] gray levels → x in self.dtype; raises ValueError on another shape."""
    if gray.ndim != 4 or gray.shape[-1] != 1:
      raise ValueError(f"{type(self).__name__} expects [B, H, W, 1] input, got shape "
                       f"{gray.shape}")
    return ((gray.astype(jnp.float32) - self.input_offset) * self.input_scale).astype(self.dtype)

  def residual(self, out):
    """The output conv's z → Φ, float32: c·tanh(z) when bounded, else z."""
    out = out.astype(jnp.float32)
    return self.residual_bound * jnp.tanh(out) if self.bounded else out


class GDCNet(HeightNet):
  """Φ(h_g): predicts the rounding residual from the 8-bit height map.

  Attributes (beyond HeightNet's):
    width: channels of every hidden convolution (64 by default; our choice).
    depth: number of residual blocks d (16 in the paper).
  """

  width: int = _DEFAULT.width
  depth: int = _DEFAULT.depth

  @nn.compact
  def __call__(self, gray):
    """gray: [B, H, W, 1] gray levels (float) → residual Φ [B, H, W, 1] float32."""
    x = self.normalized(gray)
    conv = lambda name, features=self.width, **kw: nn.Conv(
        features, (3, 3), padding="SAME", dtype=self.dtype, name=name, **kw)
    y0 = conv("head")(x)
    y = y0
    for i, dilation in enumerate(self.block_dilations()):
      y = ResidualBlock(self.width, dilation, dtype=self.dtype, name=f"block{i}")(y)
    y = conv("body")(y) + y0
    return self.residual(conv("output", features=1, kernel_init=nn.initializers.zeros,
                              bias_init=nn.initializers.zeros)(y))

  def block_dilations(self) -> tuple[int, ...]:
    """Dilation of each of the depth blocks: all 1 (module-level block_dilations)."""
    return block_dilations(self.depth)


class DilatedNet(GDCNet):
  """GDCNet whose block i convolves with dilation dilations[i mod len] (module doc).

  Attributes (beyond GDCNet's):
    dilations: the cycle of block dilations, e.g. (1, 2, 4, 8).
  """

  dilations: Sequence[int] = (1, 2, 4, 8)

  def block_dilations(self) -> tuple[int, ...]:
    """Dilation of each of the depth blocks: `dilations` cycled (module-level block_dilations)."""
    return block_dilations(self.depth, self.dilations)


class UNet(HeightNet):
  """Φ(h_g) by a multi-scale encoder–decoder with additive skips (module doc, "UNet").

  Attributes (beyond HeightNet's):
    widths: channels c_0..c_L of the levels (L down-samplings by 2).
    depth: EDSR blocks per level in the encoder (n).
    decoder_depths: EDSR blocks per decoder level 0..L−1 (m_l); empty: depth at every level.
  """

  widths: Sequence[int] = (16, 32, 48, 64, 96, 128)
  depth: int = 1
  decoder_depths: Sequence[int] = ()

  @nn.compact
  def __call__(self, gray):
    """gray: [B, H, W, 1] gray levels (any H, W ≥ 1) → residual Φ [B, H, W, 1] float32."""
    x = self.normalized(gray)
    height, width = x.shape[1:3]
    stride = 2 ** (len(self.widths) - 1)
    x = jnp.pad(x, ((0, 0), (0, -height % stride), (0, -width % stride), (0, 0)), mode="edge")
    conv = lambda features, name, **kw: nn.Conv(features, kw.pop("kernel", (3, 3)),
                                                padding="SAME", dtype=self.dtype, name=name, **kw)
    y = conv(self.widths[0], "head")(x)
    decoder = decoder_blocks(len(self.widths) - 1, self.depth, self.decoder_depths)
    skips = []
    for level, features in enumerate(self.widths):
      if level:
        y = conv(features, f"down{level}", strides=(2, 2))(y)
      for i in range(self.depth):
        y = ResidualBlock(features, residual_scale=UNET_RESIDUAL_SCALE, dtype=self.dtype,
                          name=f"enc{level}_{i}")(y)
      skips.append(y)
    for level in reversed(range(len(self.widths) - 1)):
      y = conv(self.widths[level], f"up{level}", kernel=(1, 1))(y)
      y = (jnp.repeat(jnp.repeat(y, 2, axis=1), 2, axis=2) + skips[level]) * UNET_MERGE_SCALE
      for i in range(decoder[level]):
        y = ResidualBlock(self.widths[level], residual_scale=UNET_RESIDUAL_SCALE,
                          dtype=self.dtype, name=f"dec{level}_{i}")(y)
    out = conv(1, "output", kernel_init=nn.initializers.zeros,
               bias_init=nn.initializers.zeros)(y)
    return self.residual(out[:, :height, :width])


def describe(config) -> str:
  """The network of a ModelConfig's fields (a mapping, e.g. model.json's "model") in words.

  'GDCNet width 32, depth 8'; 'GDCNet (dilated) width 32, depth 8, dilations [1, 2, 4, 8]';
  'UNet widths (16, 32, 48, 64, 96, 128), depth 1'; '…, depth 1, decoder depths (2, 1, 2, 1, 1)'.
  """
  architecture = config.get("architecture") or "gdcnet"
  if architecture == "unet":
    text = f"UNet widths {tuple(config.get('widths'))}, depth {config.get('depth')}"
    decoder = tuple(config.get("decoder_depths") or ())
    if decoder and decoder != (config.get("depth"),) * len(decoder):
      text += f", decoder depths {decoder}"
    return text
  text = (f"GDCNet{' (dilated)' if architecture == 'dilated' else ''} width "
          f"{config.get('width')}, depth {config.get('depth')}")
  if architecture == "dilated" and config.get("dilations"):
    text += f", dilations {list(config.get('dilations'))}"
  return text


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
  if cfg.architecture == "unet":
    del common["width"]
    return UNet(widths=cfg.widths, decoder_depths=cfg.decoder_depths, **common)
  return GDCNet(**common)


def init_params(model: nn.Module, rng: jax.Array, patch: int = 32):
  """Initial parameters (the 'params' collection) for a model."""
  return model.init(rng, jnp.zeros((1, patch, patch, 1), jnp.float32))["params"]


def count_params(params) -> int:
  """The number of scalars in a parameter tree (every leaf's size, summed)."""
  return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))


def grown(small: ModelConfig, large: ModelConfig) -> bool:
  """True when `large` is `small` with more blocks: equal but for depth and decoder_depths, none fewer.

  (Per level for UNet: depth and every decoder level at least small's.)
  """
  def counts(config):
    levels = max(len(config.widths) - 1, 0)
    return (config.depth, *decoder_blocks(levels, config.depth, config.decoder_depths))
  same_rest = dataclasses.replace(small, depth=large.depth, decoder_depths=large.decoder_depths)
  return (same_rest == large and len(counts(small)) == len(counts(large))
          and all(a <= b for a, b in zip(counts(small), counts(large))))


def grow_params(fresh, small):
  """Params of a grown network (:func:`grown`) that computes what `small`'s computes.

  Every entry of `small` (e.g. 'enc0_0', 'dec0_0') is copied into `fresh`,
  the freshly initialized tree of the larger network; the blocks only
  `fresh` has (e.g. 'dec0_1') keep their init but for their second
  convolution ('conv1', kernel and bias), which is zeroed: such an EDSR block
  is y + s·conv1(relu(conv0(y))) = y, so the grown network starts as the
  small one and its new blocks learn from there (the gradient of conv1 is
  relu(conv0(y)) ≠ 0). Raises ValueError when `small` holds an entry that
  `fresh` lacks or shapes differ.
  """
  def merge(fresh_tree, small_tree, path):
    if not isinstance(fresh_tree, dict):
      if small_tree is None:
        return fresh_tree
      if tuple(np.shape(small_tree)) != tuple(np.shape(fresh_tree)):
        raise ValueError(f"grow_params: {'/'.join(path)} has shape {np.shape(small_tree)}, "
                         f"the grown network {np.shape(fresh_tree)}")
      return small_tree
    if small_tree is not None:
      extra = sorted(set(small_tree) - set(fresh_tree))
      if extra:
        raise ValueError(f"grow_params: {'/'.join(path) or 'the params'} hold {extra}, which "
                         "the grown network lacks")
    out = {}
    for key, value in fresh_tree.items():
      sub = None if small_tree is None else small_tree.get(key)
      if small_tree is None and key == "conv1":
        out[key] = jax.tree_util.tree_map(jnp.zeros_like, value)  # a new block: identity
      else:
        out[key] = merge(value, sub, (*path, key))
    return out

  return merge(dict(fresh), dict(small), ())


def rebound_params(params, old_bound: float, new_bound: float):
  """Params of a bounded model for the residual bound new_bound instead of old_bound.

  The output convolution (kernel and bias) is scaled by old/new, so that
  new·tanh(old/new · z) ≈ old·tanh(z) wherever tanh is near linear: the
  network starts from the function it had (the JPEG model's fine-tuning
  start from the rounding weights, experiments/configs/jpeg.py).
  """
  ratio = float(old_bound) / float(new_bound)
  return {**params, "output": jax.tree_util.tree_map(lambda x: x * ratio, params["output"])}
