"""Test sets and test conditions.

Test images (gdc_jax.files.datasets.TestImage) come from a dataset split
(datasets.load_split) or from any folder of high-precision height maps
(:func:`load_folder`: .npy, .exr, 16-bit .png, float .tif), each mapped
linearly onto the 8-bit range over its valid pixels (NaN marks invalid ones).

A *test condition* (:func:`degrade`) replaces the 8-bit input by another one
of the same surface: b-bit levels (truth and input in units of the b-bit
step, the method told `bits=b`) or the decoded JPEG of the 8-bit levels at
quality q. Every condition is measured in 8-bit gray levels (ĥ·255/(2^b − 1)
against h_o), so its numbers compare with the 8-bit ones.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

import numpy as np

from gdc_jax.core import jpeg
from gdc_jax.core import quantize
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.files import pictures


def condition_label(bits: int = 8, jpeg_quality: int = 0) -> str:
  """'8-bit', '10-bit', '8-bit JPEG q75': the test condition in words."""
  return f"{bits}-bit" + (f" JPEG q{jpeg_quality}" if jpeg_quality else "")


def degrade(image: datasets.TestImage, bits: int = 8, jpeg_quality: int = 0) -> datasets.TestImage:
  """The same surface under another test condition: b-bit levels, or JPEG at quality q.

    bits b:     truth_b = h_o·(2^b − 1)/255, h_g = clip(round(truth_b), 0, 2^b − 1)
                (gdc_jax.core.quantize.quantize_bits: units of the b-bit step)
    JPEG q:     h_g = D(E_q(round(h_o))) (gdc_jax.core.jpeg.degrade; 8 bits only)

  `image` must be an 8-bit image without JPEG (as the loaders make them).
  Metrics are then taken in 8-bit gray levels (:func:`evaluate`), so PSNRs
  and normal errors of every condition compare on the same surface.
  """
  if image.bits != 8 or image.jpeg_quality:
    raise ValueError(f"{image.name}: already degraded to "
                     f"{condition_label(image.bits, image.jpeg_quality)}; degrade an 8-bit image")
  bits, jpeg_quality = int(bits), int(jpeg_quality)
  if not 1 <= bits <= 16:
    raise ValueError(f"bits = {bits}: use 1..16")
  if jpeg_quality:
    if bits != 8:
      raise ValueError(f"bits = {bits} with jpeg_quality = {jpeg_quality}: JPEG is 8-bit")
    if not 1 <= jpeg_quality <= 100:
      raise ValueError(f"jpeg_quality = {jpeg_quality}: use 1..100 (0: no JPEG)")
    return dataclasses.replace(image, gray=jpeg.degrade(image.truth, jpeg_quality),
                               jpeg_quality=jpeg_quality)
  if bits == 8:
    return image
  truth = np.asarray(quantize.to_bits_scale(image.truth.astype(np.float64), bits))
  gray = np.asarray(quantize.quantize(truth, bits))
  return dataclasses.replace(image, truth=truth.astype(np.float32),
                             gray=gray.astype(np.float32), bits=bits)


def height_files(folder: str | os.PathLike) -> list[Path]:
  """The height-map files of a folder (by extension, sorted by name; not recursive)."""
  folder = Path(folder)
  if not folder.is_dir():
    raise FileNotFoundError(f"{folder}: no such folder of height maps")
  return sorted(p for p in folder.iterdir()
                if p.is_file() and p.suffix.lower() in formats.HEIGHT_EXTENSIONS)


def load_folder(folder: str | os.PathLike, crop: int | None = None, anchor: str = "top-left",
                max_images: int | None = None) -> list[datasets.TestImage]:
  """Test images from a folder of high-precision height maps (see module docstring).

  8-bit PNGs (no sub-level information) and flat or empty maps are skipped
  with a warning. Images are named by file stem.
  """
  images = []
  for path in height_files(folder):
    if max_images and len(images) >= max_images:
      break
    if path.suffix.lower() == ".png" and pictures.read_raster(path).dtype == np.uint8:
      logging.warning("%s: skipped, an 8-bit PNG holds no sub-level heights", path)
      continue
    try:
      truth, mask = datasets.normalize_height(formats.read_height(path))
    except ValueError as e:
      logging.warning("%s: skipped (%s)", path, e)
      continue
    image = datasets.make_test_image(path.stem, truth, mask, crop, anchor)
    if image is None:
      logging.warning("%s: skipped, fewer than %d valid pixels in the crop", path, datasets.MIN_VALID_PIXELS)
      continue
    images.append(image)
  if not images:
    raise ValueError(f"{folder}: no usable height map ({', '.join(formats.HEIGHT_EXTENSIONS)})")
  return images
