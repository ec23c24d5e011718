"""Restoring float height maps from quantized (or JPEG'd) ones with a trained network, tiled.

    ĥ = h_g + clip(Φ(h_g), −c, c)      c = residual_bound − 1e-3 (0.499 for rounding)

Φ is any architecture of gdc_jax.core.models (GDCNet, its dilated variant, UNet).

Tiling. An output pixel depends on the input within ``radius =
ModelConfig.radius = 3 + 2·Σ_i r_i`` pixels (r_i the dilation of block i;
2d + 3 for GDCNet, whose 2d + 3 convolutions of 3×3 each reach one pixel).
The image is cut into windows of one fixed shape (at most ``tile × tile``,
see "Window size") that overlap by ``2·halo`` with ``halo = radius +
HALO_MARGIN``; each window keeps only the pixels at least ``halo`` from its
inner edges, and the kept regions tile the image exactly.

Why ``halo = radius`` is exact: a convolution of dilation r reaches r
pixels, so window padding corrupts the activations after layers 1..l only
within ρ_l = r_1 + … + r_l pixels of an inner edge, and a kept pixel needs
those activations only within radius − ρ_l pixels of itself; a kept pixel at
least `radius` pixels inside never reads a corrupted one. HALO_MARGIN is 0,
and a halo one pixel smaller breaks the agreement (both tested, for both
architectures: the outermost taps of every layer line up, so the input
pixel `radius` away is read).

Borders. The networks pad with zeros at *every* convolution ('SAME'), so the
whole-image network sees zero activations beyond the image at every layer.
Padding the input alone (even with the gray level that normalizes to 0)
would not reproduce that: a hidden layer outside the image would hold
relu(bias), not 0. So windows are never padded: they are placed inside the
image (the last window of a row or column is shifted back to end on the
image border), and a window edge that lies on an image border is exactly
where the whole-image network pads too. Every kept pixel has at least
``halo ≥ radius`` window pixels beyond it towards each inner edge. Hence
every kept pixel is computed from exactly the values the whole-image
network uses, and tiled and whole-image results agree up to the summation
order of the convolutions (float32 rounding; tests/test_inference.py). An
image smaller than a tile in some axis uses a window of the image's own size
in that axis (one window).

Multi-scale networks (UNet, stride s = 2^L). Its stride-2 grids make it
equivariant to shifts by multiples of s only, and it edge-pads its input to a
multiple of s itself. So the image is first edge-padded on the bottom and
right to a multiple of s (:func:`pad_to_stride`, what the whole-image network
does), windows and the halo are multiples of s (the halo is the radius
rounded up), every window starts at a multiple of s, and the result is
cropped back. Each window then sees its pixels on the same down-sampling
grid as the whole image, and the argument above holds level by level: the
kept pixels agree with the whole-image network (tested, including sides that
are not multiples of s).

Window size. Along each axis the windows shrink from ``tile`` to the
smallest side that needs no more of them (:func:`window_size`), which cuts
the computed overlap (1024² with tile 512 at d = 16: 9 windows of 388²,
1.29× the image's pixels, instead of 9 of 512², 2.25×).

Compilation. All windows of one call share one shape, and the batches of
one call share one size: at most ``batch_size`` windows, shrunk to the
fewest that keep the number of network calls (:func:`plan_windows`; a
single-window image runs alone), the last batch padded by repeating a
window. So the jitted apply (one per architecture, cached) compiles once per
window shape and batch size. It is compiled with
:func:`gdc_jax.core.compile_options.compiler_options` (XLA's Eigen convolutions on
CPU, which are faster here than its YNNPACK default).

Self-ensemble (``ensemble=True``). The residual is averaged over the 8
symmetries g of the square (the dihedral group D4: 4 rotations by 90°, each
with or without a mirror):

    Φ̄(h_g) = 1/8 · Σ_g g⁻¹(Φ(g(h_g)))

Each g(h_g) is restored by the same tiling (a rotation by 90° swaps H and W:
a second window shape, so one more compilation for a non-square image), the
result mapped back by g⁻¹, and the clip below applied to the mean. It costs
8 network passes (7.0× the time of a plain restore of a 256² image with the
shipped w32 d8 weights; on 7 small reliefs it gained 0.33 dB PSNR and
0.26° of capped mean normal error).

Bit depth. Heights are in units of the quantization step: a b-bit input
has levels 0..2^b − 1 (quantizing h with step q is quantizing h/q with step
1). The network's normalization (h − 127.5)/32 and its zero padding are not
offset-invariant, so each window is shifted by a whole number of levels
before the network (gdc_jax.core.quantize.window_offset): 0 when the window lies in
[0, 255] (so every 8-bit input gives bit-for-bit the network input, and the
tiling argument above, unchanged), else round(centre − 127.5). The
residual does not depend on the shift, and windows are still restored
independently; a deep image's windows may differ in offset, so its tiled
and whole-image results agree only where the offsets do. Measured with the
shipped 8-bit weights (docs/usage/gdc.md, "Bit depth and JPEG"): a gain at 4 and 6
bits, a loss at 10 and 12 bits (a surface in units of a finer step is
steeper than the 8-bit training data).

Refinement at low bit depths and the JPEG projection follow the network in
gdc_jax.restoration.pipeline, the one restore.

Consistency. 0.5·tanh can reach exactly ±0.5 in float32, and h_g ± 0.5 is a
rounding tie (half-to-even rounds 2.5 to 2 but 3.5 to 4). Clipping the
residual (the ensemble's mean, too) to ±(0.5 − 1e-3) keeps round(ĥ) == h_g
for every 8-bit h_g: the float32 spacing near 255 is 1.5e-5, far below the
1e-3 margin.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import numpy as np

from gdc_jax.core import compile_options
from gdc_jax.core import models
from gdc_jax.core import quantize

# Largest window side the network sees, and most windows per call. Measured
# with width 64, depth 16 on 2 CPU cores (python -m benchmarks.run, medians):
# the cost per window pixel is about flat from 256² to 1024² windows, so a
# larger tile mostly saves overlap (2·halo = 70 px at d = 16). A 1024² image
# took 38.5 s with tile 768, batch 2 (4 windows of 555², 1.18× its pixels,
# with the former 8-px halo margin; 547², 1.14× at margin 0) and 33.2 s with
# tile 1024, batch 1 (one window), at 1.31 / 1.65 GB peak RSS; 3600×2500
# takes 12 windows of 880×953 (1.12× its pixels) instead of 24 of 690×672
# (1.24×, tile 768 with the former 8-px halo margin). One
# window per call bounds the activations at about tile² · width · 4 bytes
# per live layer.
DEFAULT_TILE = 1024
DEFAULT_BATCH_SIZE = 1
# Window side for data deeper than 8 bits. A window is shifted by one whole number of
# levels (quantize.window_offset), so the levels far from its centre lie outside the range the
# network was trained on (64² patches): a 10-bit map spans up to 1023 levels. Smaller
# windows keep them near it. Test split, 10-bit, the bit-depth model (runs of
# `python -m experiments.evaluate --bits 10 --tile T`): the 8 full real maps 72.38 dB at
# tile 1024, 72.76 at 128, 72.78 at 64; 16 reliefs 74.50 / 74.60 / 74.64. Tile 128
# costs about 3× the time of 1024 (2·halo = 38 px of every 128), 64 about 12×.
DEEP_TILE = 128
# Smallest default window of a multi-scale network, in halos (default_tile): 8 halos keep
# the computed overlap of a large image near 1.3× its pixels.
WIDE_TILE_HALOS = 8
# Extra overlap beyond the exact dependency radius (pixels). 0: the
# radius is exact (module doc); each extra pixel costs 2 pixels of overlap
# per window seam (3600×2500 at tile 1024: 1.118× its pixels at margin 0,
# 1.146× at the former margin of 8).
HALO_MARGIN = 0
# The bounded residual is clipped to ±RESIDUAL_CLIP so h_g + Φ never ties.
RESIDUAL_CLIP = models.RESIDUAL_BOUND - 1e-3
# Smallest image side the restorer accepts: a height map needs two pixels in
# each direction for a slope (normals, meshes); smaller inputs are refused.
MIN_SIDE = 2


class Window(NamedTuple):
  """One network window along one axis: input [start, start + size), kept [keep_lo, keep_hi)."""

  start: int
  keep_lo: int
  keep_hi: int


def _round_up(value: int, multiple: int) -> int:
  return -(-int(value) // multiple) * multiple


def halo(config) -> int:
  """Overlap kept on each inner side of a window: radius + HALO_MARGIN, rounded up to the stride."""
  config = as_model_config(config)
  return _round_up(config.radius + HALO_MARGIN, config.stride)


def window_size(length: int, tile: int, halo_px: int, stride: int = 1) -> int:
  """Side of the windows along an axis: the smallest ≤ tile that needs no more windows.

  With n = ceil((L − 2·halo) / (tile − 2·halo)) windows, a side of
  ceil((L − 2·halo) / n) + 2·halo still covers L, and wastes less overlap
  than windows of the full tile (a 1024-pixel axis takes 3 windows of 388
  instead of 3 of 512 for tile 512, halo 35). With a stride s > 1 (UNet)
  length, halo and the side are multiples of s and the tile is taken down
  to one.
  """
  tile = tile // stride * stride
  if length <= tile:
    return length
  if tile <= 2 * halo_px:
    raise ValueError(f"tile {tile} must exceed twice the halo ({2 * halo_px} px)")
  n = -(-(length - 2 * halo_px) // (tile - 2 * halo_px))
  return min(tile, _round_up(-(-(length - 2 * halo_px) // n), stride) + 2 * halo_px)


def windows_1d(length: int, tile: int, halo_px: int) -> list[Window]:
  """Windows of size min(tile, length) covering [0, length) along one axis.

  Window k starts at min(k·(tile − 2·halo), length − tile); the kept ranges
  are disjoint, cover [0, length), and stay ≥ halo_px from every inner
  window edge (edges on the image border need no halo).
  """
  if length <= tile:
    return [Window(0, 0, length)]
  step = tile - 2 * halo_px
  if step <= 0:
    raise ValueError(f"tile {tile} must exceed twice the halo ({2 * halo_px} px)")
  starts = []
  s = 0
  while True:
    starts.append(min(s, length - tile))
    if s + tile >= length:
      break
    s += step
  out = []
  lo = 0
  for k, start in enumerate(starts):
    hi = length if k == len(starts) - 1 else start + tile - halo_px
    out.append(Window(start, lo, hi))
    lo = hi
  return out


class Plan(NamedTuple):
  """The windows restore runs: one shape win_h × win_w, batches of batch_size windows."""

  win_h: int
  win_w: int
  rows: list[Window]
  cols: list[Window]
  batch_size: int

  @property
  def windows(self) -> int:
    """The number of windows per image: len(rows) × len(cols)."""
    return len(self.rows) * len(self.cols)


def plan_windows(height: int, width: int, config, tile: int = DEFAULT_TILE,
                 batch_size: int = DEFAULT_BATCH_SIZE, images: int = 1) -> Plan:
  """Windows and batch size for `images` images of height × width pixels.

  config: the architecture (ModelConfig or its fields), for the halo.

  The batch size is shrunk to the fewest windows per call that keeps the
  number of calls: J windows in batches of at most B take ceil(J / B) calls,
  and ceil(J / calls) windows per call then pad at most calls − 1 windows
  (a single-window image runs alone, not beside a padded copy of itself).
  """
  halo_px, stride = halo(config), as_model_config(config).stride
  if height % stride or width % stride:
    raise ValueError(f"a {width}x{height} image is not a multiple of the network's stride "
                     f"{stride} (pad it first: pad_to_stride)")
  win_h = window_size(height, tile, halo_px, stride)
  win_w = window_size(width, tile, halo_px, stride)
  rows, cols = windows_1d(height, win_h, halo_px), windows_1d(width, win_w, halo_px)
  jobs = images * len(rows) * len(cols)
  calls = -(-jobs // max(1, int(batch_size)))
  return Plan(win_h, win_w, rows, cols, -(-jobs // calls))


@functools.lru_cache(maxsize=8)
def _jitted_apply(config: models.ModelConfig):
  """One jitted Φ per architecture: (params, gray [B, h, w, 1]) → residual [B, h, w, 1]."""
  model = models.make_model(config)
  return compile_options.jit(lambda params, gray: model.apply({"params": params}, gray))


def as_model_config(config) -> models.ModelConfig:
  """`config` as a ModelConfig: itself if it is one, else ModelConfig.from_config(config)."""
  return config if isinstance(config, models.ModelConfig) else models.ModelConfig.from_config(config)


def residual_clip(config: models.ModelConfig, bits: int = 8) -> float:
  """c − margin: the clip of a bounded model's Φ, c = config.residual_bound (gray levels).

  margin = max(1e-3, 4 ulp(2^b − 1)) keeps h_g + Φ off the rounding tie in
  float32 at every b-bit level (1e-3 up to b = 13; RESIDUAL_CLIP for the 8-bit
  rounding model).
  """
  margin = max(1e-3, 4.0 * float(np.spacing(np.float32(quantize.max_level(bits)))))
  return float(config.residual_bound) - margin


def clip_residual(residual, config: models.ModelConfig, bits: int = 8) -> np.ndarray:
  """Φ clipped to ±residual_clip for a bounded model (c = 0.5: round(h_g + Φ) == h_g), else Φ."""
  residual = np.asarray(residual, np.float32)
  if not config.bounded:
    return residual
  clip = np.float32(residual_clip(config, bits))
  return np.clip(residual, -clip, clip)


def pad_to_stride(images: np.ndarray, stride: int) -> np.ndarray:
  """[N, H, W] edge-padded on the bottom and right to multiples of `stride` (as UNet pads itself)."""
  pad_h, pad_w = -images.shape[-2] % stride, -images.shape[-1] % stride
  if not (pad_h or pad_w):
    return images
  return np.pad(images, ((0, 0), (0, pad_h), (0, pad_w)), mode="edge")


def tiled_residual(images: np.ndarray, plan: Plan, apply_fn, params,
                   progress: bool = False) -> np.ndarray:
  """Φ of float32 images [N, H, W], window by window as `plan` says, [N, H, W] float32.

  apply_fn(params, windows [B, win_h, win_w, 1] float32) → Φ [B, win_h, win_w, 1]
  is called once per batch of plan.batch_size windows, each window shifted
  by its quantize.window_offset; each window's kept region is written into the
  result (module doc, "Tiling").
  """
  batch_size = plan.batch_size
  jobs = [(i, r, c) for i in range(len(images)) for r in plan.rows for c in plan.cols]
  batches = [jobs[k:k + batch_size] for k in range(0, len(jobs), batch_size)]
  residual = np.zeros(images.shape, np.float32)
  iterator = batches
  if progress and len(batches) > 1:
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top
    iterator = tqdm(batches, desc="restore", unit="batch", leave=False)
  try:
    _fill_residual(iterator, images, plan, apply_fn, params, residual)
  finally:  # an error or Ctrl-C line never follows a half-drawn bar
    getattr(iterator, "close", lambda: None)()
  return residual


def _fill_residual(iterator, images, plan: Plan, apply_fn, params, residual) -> None:
  """The loop of tiled_residual: each batch of windows through apply_fn, kept regions written."""
  win_h, win_w, batch_size = plan.win_h, plan.win_w, plan.batch_size
  for batch in iterator:
    stack = np.empty((batch_size, win_h, win_w, 1), np.float32)
    for k, (i, r, c) in enumerate(batch):
      window = images[i, r.start:r.start + win_h, c.start:c.start + win_w]
      stack[k, ..., 0] = window - np.float32(quantize.window_offset(window))
    stack[len(batch):] = stack[0]  # fixed batch shape: one compilation
    out = np.asarray(apply_fn(params, stack))
    for k, (i, r, c) in enumerate(batch):
      residual[i, r.keep_lo:r.keep_hi, c.keep_lo:c.keep_hi] = out[
          k, r.keep_lo - r.start:r.keep_hi - r.start, c.keep_lo - c.start:c.keep_hi - c.start, 0]


# The 8 symmetries of the square (D4): g_k = rotate by 90°·(k mod 4) ∘ mirror if k ≥ 4.
DIHEDRAL = tuple(range(8))


def dihedral(images: np.ndarray, k: int) -> np.ndarray:
  """g_k(images) on the last two axes: mirror columns if k ≥ 4, then rotate 90°·(k mod 4)."""
  images = images[..., ::-1] if k >= 4 else images
  return np.rot90(images, k % 4, axes=(-2, -1))


def dihedral_inverse(images: np.ndarray, k: int) -> np.ndarray:
  """g_k⁻¹(images): rotate back by 90°·(k mod 4), then undo the mirror."""
  images = np.rot90(images, -(k % 4), axes=(-2, -1))
  return images[..., ::-1] if k >= 4 else images


def default_tile(bits: int = 8, config=None) -> int:
  """The window side restore uses when none is given: DEFAULT_TILE, or DEEP_TILE above 8 bits.

  A multi-scale network (stride > 1) takes at least WIDE_TILE_HALOS halos:
  its halo is wide (256 px for the UNet of experiments/configs/unet.py), and
  3600×2500 in windows of 1024 would compute 3.06× its pixels (2048: 1.61×;
  benchmarks.run --parts unet).
  """
  tile = DEFAULT_TILE if int(bits) <= 8 else DEEP_TILE
  if config is not None and as_model_config(config).stride > 1:
    tile = max(tile, WIDE_TILE_HALOS * halo(config))
  return tile


def tiled_restore(gray, params, config, *, tile: int | None = None,
                  batch_size: int = DEFAULT_BATCH_SIZE, progress: bool = False, mask=None,
                  apply_fn=None, ensemble: bool = False, bits: int = 8) -> np.ndarray:
  """ĥ = h_g + clip(Φ(h_g)) for one image or a batch, by tiled, batched inference.

  The network step of gdc_jax.restoration.pipeline.restore (which adds the
  model choice, refinement and the JPEG projection); only it and the
  benchmarks call this.

  Args:
    gray: 8-bit height maps in gray levels, [H, W] or [N, H, W], uint8 or
      float (values as gray levels, 0..255).
    params: the network's params (the 'params' collection), passed to apply_fn.
    config: the architecture, a ModelConfig or a ConfigDict/mapping with its fields.
    tile: window side in pixels (> 2·halo); memory grows with
      batch_size · tile² · width. None: default_tile(bits, config).
    batch_size: most windows per call of the network (see plan_windows).
    progress: show a tqdm bar when there is more than one batch.
    mask: optional validity, same shape as gray (bool); outside it the
      residual is 0, i.e. ĥ = h_g. The network still sees every pixel.
    apply_fn: Φ of a batch of windows, (params, [B, h, w, 1] float32) →
      [B, h, w, 1], unclipped; default the jitted Flax model of `config`.
      Another implementation of the same network (benchmarks' torch peer)
      runs through exactly this tiling and clip.
    ensemble: average Φ over the 8 flips and rotations (module doc,
      "Self-ensemble"); 8× the network time.
    bits: the bit depth b of gray, whose levels are 0..2^b − 1 with a step
      of 1 (module doc, "Bit depth"); sets the float32 margin of the clip.

  Returns:
    float32 ĥ with the shape of gray. For a bounded model round(ĥ) == h_g
    everywhere (|Φ| ≤ RESIDUAL_CLIP < 0.5).

  Raises:
    ValueError: wrong rank, a side below MIN_SIDE, non-finite values, or a
      tile too small for the halo.
  """
  config = as_model_config(config)
  tile = default_tile(bits, config) if tile is None else int(tile)
  gray = np.asarray(gray)
  if gray.ndim not in (2, 3):
    raise ValueError(f"expected gray of shape [H, W] or [N, H, W], got {gray.shape}")
  single = gray.ndim == 2
  images = gray[None] if single else gray
  n, height, width = images.shape
  if n == 0:
    raise ValueError("empty batch of images")
  if min(height, width) < MIN_SIDE:
    raise ValueError(
        f"image of {width}x{height} pixels is smaller than the minimum {MIN_SIDE}x{MIN_SIDE}")
  images = images.astype(np.float32)
  if not np.all(np.isfinite(images)):
    raise ValueError("gray levels contain NaN or Inf")
  top = quantize.max_level(bits)
  if bits > 8 and (images.min() < 0 or images.max() > top):
    raise ValueError(f"{bits}-bit gray levels must lie in 0..{top}, got "
                     f"{images.min():g}..{images.max():g}")
  if mask is not None:
    mask = np.asarray(mask, bool)
    if mask.shape != gray.shape:
      raise ValueError(f"mask shape {mask.shape} differs from gray shape {gray.shape}")
    mask = mask[None] if single else mask
  if apply_fn is None:
    apply_fn, params = _jitted_apply(config), jax.device_put(params)

  residual = np.zeros(images.shape, np.float32)
  symmetries = DIHEDRAL if ensemble else DIHEDRAL[:1]
  for k in symmetries:
    moved = dihedral(images, k)
    padded = pad_to_stride(moved, config.stride)
    plan = plan_windows(*padded.shape[1:], config, tile, batch_size, n)
    moved_residual = tiled_residual(padded, plan, apply_fn, params, progress)
    residual += dihedral_inverse(moved_residual[:, :moved.shape[1], :moved.shape[2]], k)
  residual = clip_residual(residual / np.float32(len(symmetries)), config, bits)
  if mask is not None:
    residual = np.where(mask, residual, np.float32(0.0))
  restored = images + residual
  return restored[0] if single else restored


def restore_whole(gray, params, config) -> np.ndarray:
  """ĥ of one [H, W] image in a single network call (reference for tests; memory ∝ H·W)."""
  config = as_model_config(config)
  gray = np.asarray(gray, np.float32)
  residual = _jitted_apply(config)(params, gray[None, ..., None])[0, ..., 0]
  return gray + clip_residual(residual, config)
