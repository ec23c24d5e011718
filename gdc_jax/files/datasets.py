"""Dataset folders: the manifest, its samples and splits, and the test images read from them.

A dataset directory (written by ``data_gen``) holds ``manifest.json``::

    {"format": "gdc_jax.dataset/1", "resolution": 512,
     "samples": [{"id": "s00000_v00", "scene": 0, "view": 0, "split": "train",
                  "height": "samples/s00000_v00/height.exr",
                  "gray": "samples/s00000_v00/gray.png",
                  "mask": "samples/s00000_v00/mask.png",
                  "record": "samples/s00000_v00/record.json"}, ...]}

with paths relative to the directory; ``height.exr`` is float32 [H, W] in gray
levels (background 0), ``mask.png`` uint8 with 255 = relief.

A *test image* (:class:`TestImage`) is a triple (h_o, h_g, mask): the float
truth h_o in gray levels, its 8-bit version h_g = clip(round(h_o), 0, 255)
and the valid pixels. :func:`load_samples` is the one loader of dataset
samples as test images, used by training's validation set
(gdc_jax.training.data.eval_set) and by every test set
(gdc_jax.evaluation.testsets) alike; :func:`make_test_image` maps any height
map onto the 8-bit range over its valid pixels,
    h_o = 255 · (h − min h) / (max h − min h),
and crops it (top-left, or centred on the mask's centroid) after the mapping,
so a crop keeps the slopes it has in the full map.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from gdc_jax import errors
from gdc_jax.core import quantize
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import pictures

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "gdc_jax.dataset/1"
SPLITS = ("train", "val", "test")
_PATH_FIELDS = ("height", "gray", "mask", "record")


class DatasetError(errors.UserError, ValueError):
  """A dataset directory or manifest that cannot be used (names file and field)."""


def require_dataset_dir(config, maker: str) -> Path:
  """Path(config.dataset_dir); a DatasetError naming `maker` (the main that makes one) if empty."""
  if not config.dataset_dir:
    raise DatasetError(f"config.dataset_dir is empty: make a dataset with data_gen ({maker} "
                       "does) and set it")
  return Path(config.dataset_dir)


# ----------------------------------------------------------------------------
# Manifest


@dataclasses.dataclass(frozen=True)
class Sample:
  """One manifest entry, with absolute paths."""

  id: str
  scene: int
  view: int
  split: str
  height: Path
  gray: Path
  mask: Path
  record: Path

  @property
  def part(self) -> str:
    """The part of a combined dataset the sample belongs to (ids "<part>/…"), '' when none."""
    return self.id.split("/", 1)[0] if "/" in self.id else ""


@dataclasses.dataclass(frozen=True)
class Manifest:
  """A validated dataset manifest."""

  root: Path
  resolution: int
  samples: tuple[Sample, ...]

  def split(self, name: str) -> tuple[Sample, ...]:
    """The samples of one split ('train', 'val' or 'test'), in manifest order."""
    if name not in SPLITS:
      raise DatasetError(f"unknown split {name!r}; choose one of {SPLITS}")
    return tuple(s for s in self.samples if s.split == name)


def load_manifest(dataset_dir: str | os.PathLike, check_files: bool = True) -> Manifest:
  """Reads and validates ``<dataset_dir>/manifest.json``.

  Args:
    dataset_dir: the dataset directory.
    check_files: also check that every sample's height, gray and mask files
      exist (one stat each).

  Raises:
    DatasetError: missing or malformed manifest; the message names the file
      and the field (``samples[3].split``).
  """
  root = Path(dataset_dir).absolute()
  path = root / MANIFEST
  if not path.is_file() and (root / "manifest.parts").is_dir():
    raise DatasetError(
        f"{path}: no dataset manifest yet, but shard parts in {root / 'manifest.parts'}: once "
        f"every shard has finished, run `python -m data_gen.make_dataset --merge {root}`")
  if not path.is_file():
    raise DatasetError(
        f"{path}: no dataset manifest here; make a dataset with data_gen or set "
        "config.dataset_dir to a folder that has one")
  try:
    record = formats.read_json(path)
  except atomic.FormatError as e:
    raise DatasetError(str(e)) from e
  if not isinstance(record, dict):
    raise DatasetError(f"{path}: expected a JSON object, got {type(record).__name__}")
  if record.get("format") != MANIFEST_FORMAT:
    raise DatasetError(
        f"{path}: field 'format' is {record.get('format')!r}, expected {MANIFEST_FORMAT!r}")
  resolution = record.get("resolution")
  if not isinstance(resolution, int) or isinstance(resolution, bool) or resolution <= 0:
    raise DatasetError(f"{path}: field 'resolution' must be a positive integer, got {resolution!r}")
  entries = record.get("samples")
  if not isinstance(entries, list) or not entries:
    raise DatasetError(f"{path}: field 'samples' must be a non-empty list")
  samples = []
  seen = set()
  for i, entry in enumerate(entries):
    where = f"{path}: samples[{i}]"
    if not isinstance(entry, dict):
      raise DatasetError(f"{where} must be an object, got {type(entry).__name__}")
    for name, kind in (("id", str), ("scene", int), ("view", int), ("split", str)):
      if name not in entry:
        raise DatasetError(f"{where} has no field {name!r}")
      if not isinstance(entry[name], kind) or isinstance(entry[name], bool):
        raise DatasetError(f"{where}.{name} must be {kind.__name__}, got {entry[name]!r}")
    if entry["split"] not in SPLITS:
      raise DatasetError(f"{where}.split is {entry['split']!r}; expected one of {SPLITS}")
    if entry["id"] in seen:
      raise DatasetError(f"{where}.id {entry['id']!r} appears twice")
    seen.add(entry["id"])
    paths = {}
    for name in _PATH_FIELDS:
      value = entry.get(name)
      if not isinstance(value, str) or not value:
        raise DatasetError(f"{where}.{name} must be a relative path string, got {value!r}")
      paths[name] = root / value
      if check_files and name != "record" and not paths[name].is_file():
        raise DatasetError(f"{where}.{name}: file {paths[name]} does not exist")
    samples.append(Sample(id=entry["id"], scene=entry["scene"], view=entry["view"],
                          split=entry["split"], **paths))
  return Manifest(root=root, resolution=resolution, samples=tuple(samples))


def read_sample(sample: Sample) -> tuple[np.ndarray, np.ndarray]:
  """(height float32 [H, W] gray levels, mask bool [H, W]) of one sample, checked."""
  height = formats.read_exr(sample.height)
  if height.ndim != 2:
    raise DatasetError(f"{sample.height}: expected a one-channel [H, W] height map, "
                       f"got shape {height.shape}")
  if not np.all(np.isfinite(height)):
    raise DatasetError(f"{sample.height}: height map has non-finite values")
  mask = pictures.read_raster(sample.mask)
  if mask.ndim == 3:
    mask = mask[..., 0]
  if mask.shape != height.shape:
    raise DatasetError(f"{sample.mask}: mask shape {mask.shape} differs from the height map's "
                       f"{height.shape} ({sample.height})")
  return height.astype(np.float32), mask > 127


# ----------------------------------------------------------------------------
# Test images: one loader for validation and every test set

CROP_ANCHORS = ("top-left", "center")
MIN_VALID_PIXELS = 4


# ----------------------------------------------------------------------------
# Test images


@dataclasses.dataclass(frozen=True)
class TestImage:
  """Name, truth h_o and input h_g (float32 [H, W]), mask bool [H, W], and the test condition.

  The condition (:func:`degrade`): `bits` b, with truth and input in units
  of the b-bit step (levels 0..2^b − 1; 8: gray levels), and `jpeg_quality`
  q (0: none), with the input the decoded JPEG of the 8-bit levels.
  """

  __test__ = False  # not a pytest class

  name: str
  truth: np.ndarray
  gray: np.ndarray
  mask: np.ndarray
  bits: int = 8
  jpeg_quality: int = 0

  def in_gray_levels(self, levels: np.ndarray) -> np.ndarray:
    """Heights in the input's levels → 8-bit gray levels, ·255/(2^b − 1) (as is at 8 bits)."""
    if self.bits == 8:
      return levels
    return np.asarray(quantize.from_bits_scale(np.asarray(levels, np.float64), self.bits),
                      np.float32)


def normalize_height(height) -> tuple[np.ndarray, np.ndarray]:
  """Maps a height map linearly onto [0, 255] over its valid (finite) pixels.

    h_o = 255 · (h − min h) / (max h − min h)   on valid pixels,   0 elsewhere

  Returns (h_o float32 [H, W], mask bool [H, W]). ValueError if no pixel is
  valid or the valid pixels are all equal (no relief to restore).
  """
  height = np.asarray(height, np.float64)
  mask = np.isfinite(height)
  if not mask.any():
    raise ValueError("height map has no finite value")
  lo, hi = float(height[mask].min()), float(height[mask].max())
  if not hi > lo:
    raise ValueError(f"height map is flat (all valid values equal {lo})")
  scale = quantize.MAX_LEVEL_8BIT / (hi - lo)
  mapped = np.where(mask, (np.where(mask, height, lo) - lo) * scale, 0.0)
  return mapped.astype(np.float32), mask


def crop_origin(mask: np.ndarray, crop: int, anchor: str = "top-left") -> tuple[int, int]:
  """(top, left) of a crop × crop window: the image corner, or centred on the mask centroid."""
  if anchor not in CROP_ANCHORS:
    raise ValueError(f"unknown crop anchor {anchor!r}; use one of {CROP_ANCHORS}")
  h, w = mask.shape
  if anchor == "top-left":
    return 0, 0
  rows, cols = np.nonzero(mask)
  centre = (rows.mean(), cols.mean()) if rows.size else (h / 2, w / 2)
  top = int(np.clip(round(centre[0] - crop / 2), 0, max(h - crop, 0)))
  left = int(np.clip(round(centre[1] - crop / 2), 0, max(w - crop, 0)))
  return top, left


def make_test_image(name: str, truth, mask=None, crop: int | None = None,
                    anchor: str = "top-left") -> TestImage | None:
  """A TestImage from a truth in gray levels (cropped if asked); None if too small or flat.

  None when the crop has fewer than MIN_VALID_PIXELS valid pixels or its
  valid heights are all equal (e.g. a render whose mesh had no usable
  normals).

  A crop larger than the image keeps the whole image along that axis.
  """
  truth = np.asarray(truth, np.float32)
  mask = np.ones(truth.shape, bool) if mask is None else np.asarray(mask, bool)
  if crop:
    top, left = crop_origin(mask, int(crop), anchor)
    truth = truth[top:top + crop, left:left + crop]
    mask = mask[top:top + crop, left:left + crop]
  if mask.sum() < MIN_VALID_PIXELS or min(truth.shape) < 2:
    return None
  if np.ptp(truth[mask]) == 0:  # flat: nothing to restore, and the input's PSNR is infinite
    return None
  truth = np.where(mask, truth, 0.0).astype(np.float32)
  gray = np.asarray(quantize.quantize(truth), np.float32)
  return TestImage(name=name, truth=truth, gray=gray, mask=mask)


def load_samples(samples: Sequence[Any], crop: int | None = None, anchor: str = "center",
                 max_images: int | None = None) -> list[TestImage]:
  """Test images of dataset samples (gdc_jax.files.datasets.Sample), in order: the one dataset loader.

  Used by :func:`load_split` and by training-time validation
  (gdc_jax.training.data.eval_set). Heights are already in gray levels; each is
  cropped (:func:`crop_origin`) and quantized by :func:`make_test_image`.
  Samples with no relief pixel in the crop, or a flat one, are skipped with a warning;
  `max_images` counts the images kept.
  """
  images = []
  for sample in samples:
    if max_images and len(images) >= max_images:
      break
    height, mask = read_sample(sample)
    image = make_test_image(sample.id, height, mask, crop, anchor)
    if image is None:
      logging.warning("%s: skipped, no relief (or a flat one) in the crop", sample.id)
      continue
    images.append(image)
  return images


def load_split(dataset_dir: str | os.PathLike, split: str = "test", crop: int | None = None,
               anchor: str = "center", max_images: int | None = None,
               part: str | None = None) -> list[TestImage]:
  """Test images from one split of a data_gen dataset (heights already in gray levels).

  `part`: only the samples of that part of a combined dataset (ids "<part>/…",
  data_gen.dataset.combine_datasets), e.g. 'meshes' or 'meshes_1024'.
  """
  manifest = load_manifest(dataset_dir)
  samples = manifest.split(split)
  if part:
    samples = tuple(s for s in samples if s.part == part)
  if not samples:
    where = f" of part {part!r}" if part else ""
    raise ValueError(f"{manifest.root}: no sample in split {split!r}{where}")
  images = load_samples(samples, crop, anchor, max_images)
  if not images:
    raise ValueError(f"{manifest.root}: no {split!r} sample has relief pixels")
  return images


def split_exists(dataset_dir: str | os.PathLike, split: str) -> bool:
  """Whether the dataset has at least one sample in `split`."""
  return bool(load_manifest(dataset_dir, check_files=False).split(split))


# ----------------------------------------------------------------------------
# Methods


RestoreFn = Callable[..., np.ndarray]  # (h_g, mask[, bits=b]) -> ĥ
