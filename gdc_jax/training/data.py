"""Training and validation data: dataset samples → random patches → batches.

Training patches (:func:`make_patch`) are a pure function of (seed, k), k the
global index of the patch in the stream: patch k belongs to step
k // global_batch. So a batch depends only on (seed, step), a run resumed at
step s reads exactly the batches an uninterrupted run reads, and the data
position to checkpoint is the step itself. For each patch:

  1. image   i ~ U{0..N−1} (shared by ``patches_per_image`` consecutive
             patches, which lets one decoded image serve several patches);
             with ``sample_by`` = 'part', a part p of a combined dataset
             (ids "<part>/…") ~ U{parts} first, then i ~ U{images of p}, so
             that every part gives the same share of patches whatever its
             image count (a few large 1024² images beside many 256² ones),
  2. centre  a pixel drawn from the relief mask with probability
             ``mask_fraction`` (else from the whole image), placed at a random
             position inside a P × P window clipped to the image,
  3. augment k₉₀ ~ U{0..3} rotations by 90°, a left-right flip with
             probability ½, then heights h' = clip(s·h + o, 0, 255) with
             s ~ U[scale_min, scale_max] (lowered if needed so that
             s·max(h) + o stays ≤ 255) and a sub-level offset o ~ U[−o_max, o_max],
  4. quantize g = clip(round(h'), 0, 255) on the fly (gdc_jax.core.quantize),
  4b. bits    (when config.bits_max > 0) the patch at b ~ U{bits_min..bits_max}
             bits instead: h'·(2^b − 1)/255 quantized with step 1, shifted by
             its whole-level window offset (_bits_patch),
  5. JPEG     (when config.jpeg_quality_max > 0) g = D(E_q(g)), g encoded as
             JPEG at quality q ~ U{jpeg_quality_min..jpeg_quality_max} and
             decoded (gdc_jax.core.jpeg.jpeg_roundtrip, Pillow).

The offset moves the rounding residual r = h' − g without changing the
surface's shape, and the scale changes slopes, so the network cannot learn
the dataset's particular height values.

Batches are dicts of float32 numpy arrays [B, P, P, 1]: 'gray' (h_g),
'truth' (h_o) and 'mask' ({0, 1}). The stream runs on grain: a MapDataset of
patch indices, mapped by worker threads with a prefetch buffer, then batched;
each process of a multi-host run reads its own slice of every global batch.
The validation set (:func:`eval_set`) is fixed crops of the dataset's val
samples (gdc_jax.files.datasets.load_samples).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Iterator, Sequence

import grain
import numpy as np

from gdc_jax.core import jpeg
from gdc_jax.core import quantize
from gdc_jax.files import datasets
from gdc_jax.training import patch_store


class ImageSource:
  """Random access to the (height, mask, mask pixel indices) of some samples.

  Decoded images are kept in an LRU cache of ``cache_size`` entries (0: keep
  all), shared by the loader threads; a miss reads the EXR and PNG again.
  """

  def __init__(self, samples: Sequence[datasets.Sample], cache_size: int = 0):
    if not samples:
      raise datasets.DatasetError("no samples to read")
    self.samples = tuple(samples)
    self._load = functools.lru_cache(maxsize=cache_size or None)(self._read)

  def __len__(self) -> int:
    return len(self.samples)

  def _read(self, index: int):
    height, mask = datasets.read_sample(self.samples[index])
    return height, mask, np.flatnonzero(mask)

  def __getitem__(self, index: int):
    """(height [H, W] float32, mask [H, W] bool, flat indices of mask pixels)."""
    return self._load(int(index))

  def __getstate__(self):  # The cache is per process.
    return {"samples": self.samples, "cache_size": self._load.cache_parameters()["maxsize"]}

  def __setstate__(self, state):
    self.__init__(state["samples"], state["cache_size"] or 0)


# ----------------------------------------------------------------------------
# Patches


@dataclasses.dataclass(frozen=True)
class PatchOptions:
  """How training patches are drawn and augmented (config fields of the same name).

  No defaults here: they live in experiments/configs/default.py.
  """

  patch: int
  mask_fraction: float
  patches_per_image: int
  augment_flips: bool
  augment_rotations: bool
  height_scale_min: float
  height_scale_max: float
  height_offset_max: float
  # JPEG degradation (step 5 of the module doc): quality ~ U{min..max}; 0: off.
  # Defaults only so that configs and callers from before the fields keep working.
  jpeg_quality_min: int = 0
  jpeg_quality_max: int = 0
  # Bit depth (step 4b of the module doc): b ~ U{bits_min..bits_max}; 0: 8-bit only.
  bits_min: int = 0
  bits_max: int = 0
  # With JPEG: give each patch its quantization table ('jpeg_table', [8, 8]), for the
  # projection of gdc_jax.training.train.train_step (gdc_jax.core.jpeg.project_coefficients_jax).
  jpeg_projection: bool = False
  # Step 1 of the module doc: 'image' (every image equally likely) or 'part' (every part).
  sample_by: str = "image"

  def __post_init__(self):
    if self.sample_by not in SAMPLE_BY:
      raise ValueError(f"config.sample_by {self.sample_by!r} is not one of {SAMPLE_BY}")

  @classmethod
  def from_config(cls, config) -> "PatchOptions":
    """The options from the training config's fields of the same names."""
    return cls(**{f.name: config[f.name] for f in dataclasses.fields(cls) if f.name in config})


SAMPLE_BY = ("image", "part")


@functools.lru_cache(maxsize=8)
def _part_members(parts: tuple[str, ...]) -> tuple[np.ndarray, ...]:
  """Indices of the samples of each part (sorted by name), from each sample's Sample.part."""
  return tuple(np.flatnonzero(np.array(parts) == p) for p in sorted(set(parts)))


def draw_image(source, options: PatchOptions, rng: np.random.Generator) -> int:
  """Step 1 of the module doc: the index of the source image a patch group is cut from."""
  if options.sample_by == "part":
    members = _part_members(tuple(s.part for s in source.samples))
    group = members[int(rng.integers(len(members)))]
    return int(group[rng.integers(group.size)])
  return int(rng.integers(len(source)))


def _rng(seed: int, *indices: int) -> np.random.Generator:
  return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *map(int, indices)]))


def make_patch(source: ImageSource, options: PatchOptions, seed: int, index: int) -> dict:
  """Patch number `index` of the stream of `seed` (see the module docstring).

  Returns:
    dict of float32 [P, P, 1]: 'gray' = clip(round(h'), 0, 255) (JPEG'd when
    options say so), 'truth' = h', 'mask' ∈ {0, 1}; with options.jpeg_projection
    also 'jpeg_table' [8, 8], the JPEG's quantization table.
  """
  p = options.patch
  group = index // max(1, options.patches_per_image)
  image = draw_image(source, options, _rng(seed, 0, group))
  height, mask, mask_pixels = source[image]
  h, w = height.shape
  if p > h or p > w:
    raise datasets.DatasetError(f"patch {p} is larger than the image {w}x{h} ({source.samples[image].height})")
  rng = _rng(seed, 1, index)
  if mask_pixels.size and rng.random() < options.mask_fraction:
    flat = mask_pixels[rng.integers(mask_pixels.size)]
  else:
    flat = rng.integers(h * w)
  row, col = divmod(int(flat), w)
  top = int(np.clip(row - rng.integers(p), 0, h - p))
  left = int(np.clip(col - rng.integers(p), 0, w - p))
  truth = height[top:top + p, left:left + p]
  valid = mask[top:top + p, left:left + p]
  if options.augment_rotations:
    k = int(rng.integers(4))
    truth, valid = np.rot90(truth, k), np.rot90(valid, k)
  if options.augment_flips and rng.random() < 0.5:
    truth, valid = truth[:, ::-1], valid[:, ::-1]
  scale = rng.uniform(options.height_scale_min, options.height_scale_max)
  offset = rng.uniform(-options.height_offset_max, options.height_offset_max)
  peak = float(truth.max())
  if peak > 0.0:
    scale = min(scale, (quantize.MAX_LEVEL_8BIT - max(offset, 0.0)) / peak)
  truth = np.clip(scale * truth.astype(np.float32) + np.float32(offset), 0.0,
                  quantize.MAX_LEVEL_8BIT)
  truth = truth.astype(np.float32)
  gray = quantize.quantize(truth).astype(np.float32)
  if options.bits_max:
    truth, gray = _bits_patch(truth, int(rng.integers(options.bits_min, options.bits_max + 1)))
  if options.jpeg_quality_max:
    quality = int(rng.integers(options.jpeg_quality_min, options.jpeg_quality_max + 1))
    gray = jpeg.jpeg_roundtrip(gray.astype(np.uint8), quality).astype(np.float32)
  patch = {"gray": gray[..., None], "truth": truth[..., None],
           "mask": valid.astype(np.float32)[..., None]}
  if options.jpeg_quality_max and options.jpeg_projection:
    patch["jpeg_table"] = jpeg.quantization_table(quality).astype(np.float32)
  return patch


def _bits_patch(truth: np.ndarray, bits: int) -> tuple[np.ndarray, np.ndarray]:
  """(truth, gray) of a patch at b bits, in levels shifted as inference shifts a window.

  truth_b = h'·(2^b − 1)/255 and gray = quantize(truth_b, b) (gdc_jax.core.quantize,
  in units of the b-bit step), both minus the window's whole-level offset
  (gdc_jax.core.quantize.window_offset), so the network sees what it sees at
  restore time.
  """
  truth = quantize.to_bits_scale(truth.astype(np.float64), bits)
  gray = quantize.quantize(truth, bits)
  offset = quantize.window_offset(gray)
  return (truth - offset).astype(np.float32), (gray - offset).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class _PatchAt:
  """Maps a process-local stream position to its patch (picklable for grain)."""

  source: ImageSource
  options: PatchOptions
  seed: int
  global_batch: int
  local_batch: int
  process_index: int

  def __call__(self, position: int) -> dict:
    step, slot = divmod(int(position), self.local_batch)
    index = step * self.global_batch + self.process_index * self.local_batch + slot
    return make_patch(self.source, self.options, self.seed, index)


def train_batches(manifest: datasets.Manifest, config, *, start_step: int = 0, num_steps: int | None = None,
                  process_index: int = 0, process_count: int = 1,
                  split: str = "train") -> Iterator[dict]:
  """Iterator over this process's training batches from `start_step`.

  Args:
    manifest: the dataset.
    config: fields ``batch`` (global batch size), ``seed``, ``data_threads``,
      ``data_prefetch``, ``image_cache`` (EXR/PNG only) and the
      :class:`PatchOptions` fields. The images come from the dataset's packed
      form when it has one (:func:`open_source`; ``python -m data_gen.pack``).
    start_step: the first step to read (resume position).
    num_steps: number of batches (default: up to ``config.steps``).
    process_index, process_count: this process's slice of each global batch
      (``jax.process_index()``, ``jax.process_count()``).

  Yields:
    dicts 'gray', 'truth', 'mask' of float32 [batch / process_count, P, P, 1];
    batch number n is step start_step + n of the run.
  """
  if config.batch % process_count:
    raise ValueError(f"config.batch = {config.batch} is not divisible by {process_count} processes")
  local_batch = config.batch // process_count
  if num_steps is None:
    num_steps = int(config.steps) - start_step
  source = open_source(manifest, manifest.split(split) or _no_split(manifest, split),
                       cache_size=config.image_cache)
  patch_at = _PatchAt(source, PatchOptions.from_config(config), int(config.seed),
                      config.batch, local_batch, process_index)
  positions = grain.MapDataset.range(start_step * local_batch,
                                     (start_step + max(num_steps, 0)) * local_batch)
  read_options = grain.ReadOptions(num_threads=int(config.data_threads),
                                   prefetch_buffer_size=int(config.data_prefetch))
  dataset = (positions.map(patch_at)
             .to_iter_dataset(read_options)
             .batch(local_batch, drop_remainder=True))
  return iter(dataset)


def open_source(manifest: datasets.Manifest, samples: Sequence[datasets.Sample], cache_size: int = 0):
  """The packed form of the dataset when it has one (gdc_jax.training.patch_store), else the EXR/PNG files.

  Both give the same arrays, so the same patches; the packed one maps an
  image per access (host memory independent of the dataset size), the
  EXR/PNG one decodes it (kept in a cache of `cache_size` images, 0: all).
  """
  if patch_store.has_packed(manifest.root):
    return patch_store.PackedSource(manifest.root, samples)
  return ImageSource(samples, cache_size=cache_size)


def _no_split(manifest: datasets.Manifest, split: str):
  raise datasets.DatasetError(f"{manifest.root / datasets.MANIFEST}: no sample has split {split!r}")


# ----------------------------------------------------------------------------
# Validation set


def eval_set(manifest: datasets.Manifest, split: str = "val", crop: int | None = 256,
             max_images: int | None = None) -> dict[str, np.ndarray]:
  """A fixed evaluation set: one crop (or the whole image) per sample of `split`, stacked.

  The images are those of :func:`gdc_jax.files.datasets.load_samples` (the loader
  of every test set): a `crop` × `crop` window centred on the centroid of the
  relief mask and clipped to the image, no augmentation, gray =
  clip(round(h), 0, 255); samples whose crop holds no relief pixel are skipped.

  Args:
    manifest: the dataset.
    split: 'val' (default) or 'test'.
    crop: side of the crops in pixels; None or 0 for whole images.
    max_images: keep the first this many usable samples (manifest order).

  Returns:
    dict 'gray', 'truth', 'mask' float32 [N, C, C, 1] and 'ids' (list of str).
  """
  samples = manifest.split(split) or _no_split(manifest, split)
  images = datasets.load_samples(samples, crop or None, "center", max_images or None)
  if not images:
    raise datasets.DatasetError(f"{manifest.root / datasets.MANIFEST}: no {split!r} sample has relief pixels")
  for image in images:
    if crop and image.truth.shape != (crop, crop):
      raise datasets.DatasetError(f"eval crop {crop} is larger than the image {image.name} "
                         f"({image.truth.shape[1]}x{image.truth.shape[0]})")
  shapes = {image.truth.shape for image in images}
  if len(shapes) > 1:
    raise datasets.DatasetError(f"{manifest.root / datasets.MANIFEST}: {split!r} images differ in size {shapes}; "
                       "set an eval crop")
  stack = lambda xs: np.stack(xs).astype(np.float32)[..., None]
  return {"gray": stack([im.gray for im in images]), "truth": stack([im.truth for im in images]),
          "mask": stack([im.mask for im in images]), "ids": [im.name for im in images]}
