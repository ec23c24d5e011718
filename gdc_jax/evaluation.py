"""Evaluation of restored height maps on a test set: tables, histograms, lit close-ups.

A *test image* is a triple (h_o, h_g, mask): the float truth h_o in gray
levels, its 8-bit version h_g = clip(round(h_o), 0, 255) and the valid pixels.
Test images come from

  * a dataset split (:func:`load_split`, a data_gen manifest): h_o is the
    stored EXR height (already in gray levels), the mask its relief mask;
  * any folder of high-precision height maps (:func:`load_folder`: .npy, .exr,
    16-bit .png, float .tif): each map is mapped linearly onto the 8-bit range
    over its valid pixels,
        h_o = 255 · (h − min h) / (max h − min h),
    NaN marking invalid pixels (mask False, h_o = 0 there), then quantized.

Optionally each is cropped to `crop` × `crop` (top-left, as the table of
METHOD.md, or centred on the mask's centroid) after the mapping, so a crop
keeps the slopes it has in the full map.

A *test condition* (:func:`degrade`) replaces the 8-bit input by another one
of the same surface: b-bit levels (truth and input in units of the b-bit
step, the method told `bits=b`) or the decoded JPEG of the 8-bit levels at
quality q. Every condition is measured in 8-bit gray levels (ĥ·255/(2^b − 1)
against h_o), so its numbers compare with the 8-bit ones.

A *method* maps (h_g, mask) to ĥ: a trained checkpoint
(:func:`checkpoint_method`, tiled inference) or a classical baseline
(:func:`baseline_method`) whose parameters are tuned on the VALIDATION split
of a dataset (:func:`tune_baselines`, cached as JSON), never on test images.
The 8-bit input itself (baseline '8bit', ĥ = h_g) is always the first row.

Per image and method :func:`evaluate` measures, over the valid pixels / faces
(:mod:`gdc_jax.metrics`):
  psnr_db          10·log10(255² / MSE)
  capped_mean_deg  the paper's mean normal error (Eq. 9: θ if θ < 10°, else 90°)
  mean_deg         the plain mean face angle θ
  max_deg          the largest θ
  bad_percent      faces with θ ≥ 10°
  seconds          wall time of the restoration (jitted methods are compiled on
                   the first image before the clock starts)
and :func:`write_report` writes per-image and average tables (Markdown and
CSV), the PSNR histogram of the paper's Fig. 7 and lit renderings
(:mod:`gdc_jax.shading`) of close-ups where the 8-bit false contours are worst.
Averages are means over images of the per-image values (as the paper's
"Avg" rows).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy import ndimage

import gdc_jax
from gdc_jax import baselines
from gdc_jax import geometry
from gdc_jax import io
from gdc_jax import metrics
from gdc_jax import quantize
from gdc_jax import shading

MAX_GRAY = 255.0
INPUT_METHOD = "8bit"
CROP_ANCHORS = ("top-left", "center")
METRIC_KEYS = ("psnr_db", "capped_mean_deg", "mean_deg", "max_deg", "bad_percent", "seconds")
METRIC_TITLES = {
    "psnr_db": "PSNR (dB)",
    "capped_mean_deg": "capped mean (°)",
    "mean_deg": "mean (°)",
    "max_deg": "max (°)",
    "bad_percent": "bad faces (%)",
    "seconds": "s / image",
}
TUNED_PARAMS_JSON = "tuned_params.json"
CLOSEUP_COLUMNS = 5  # panels per row of a close-up figure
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


def condition_label(bits: int = 8, jpeg_quality: int = 0) -> str:
  """'8-bit', '10-bit', '8-bit JPEG q75': the test condition in words."""
  return f"{bits}-bit" + (f" JPEG q{jpeg_quality}" if jpeg_quality else "")


def degrade(image: TestImage, bits: int = 8, jpeg_quality: int = 0) -> TestImage:
  """The same surface under another test condition: b-bit levels, or JPEG at quality q.

    bits b:     truth_b = h_o·(2^b − 1)/255, h_g = clip(round(truth_b), 0, 2^b − 1)
                (gdc_jax.quantize.quantize_bits: units of the b-bit step)
    JPEG q:     h_g = D(E_q(round(h_o))) (gdc_jax.jpeg.degrade; 8 bits only)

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
    from gdc_jax import jpeg  # pylint: disable=g-import-not-at-top  (Pillow)
    return dataclasses.replace(image, gray=jpeg.degrade(image.truth, jpeg_quality),
                               jpeg_quality=jpeg_quality)
  if bits == 8:
    return image
  truth = np.asarray(quantize.to_bits_scale(image.truth.astype(np.float64), bits))
  gray = np.asarray(quantize.quantize(truth, bits))
  return dataclasses.replace(image, truth=truth.astype(np.float32),
                             gray=gray.astype(np.float32), bits=bits)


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
  mapped = np.where(mask, (np.where(mask, height, lo) - lo) * (MAX_GRAY / (hi - lo)), 0.0)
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


def height_files(folder: str | os.PathLike) -> list[Path]:
  """The height-map files of a folder (by extension, sorted by name; not recursive)."""
  folder = Path(folder)
  if not folder.is_dir():
    raise FileNotFoundError(f"{folder}: no such folder of height maps")
  return sorted(p for p in folder.iterdir()
                if p.is_file() and p.suffix.lower() in io.HEIGHT_EXTENSIONS)


def load_folder(folder: str | os.PathLike, crop: int | None = None, anchor: str = "top-left",
                max_images: int | None = None) -> list[TestImage]:
  """Test images from a folder of high-precision height maps (see module docstring).

  8-bit PNGs (no sub-level information) and flat or empty maps are skipped
  with a warning. Images are named by file stem.
  """
  images = []
  for path in height_files(folder):
    if max_images and len(images) >= max_images:
      break
    if path.suffix.lower() == ".png" and io.read_raster(path).dtype == np.uint8:
      logging.warning("%s: skipped, an 8-bit PNG holds no sub-level heights", path)
      continue
    try:
      truth, mask = normalize_height(io.read_height(path))
    except ValueError as e:
      logging.warning("%s: skipped (%s)", path, e)
      continue
    image = make_test_image(path.stem, truth, mask, crop, anchor)
    if image is None:
      logging.warning("%s: skipped, fewer than %d valid pixels in the crop", path, MIN_VALID_PIXELS)
      continue
    images.append(image)
  if not images:
    raise ValueError(f"{folder}: no usable height map ({', '.join(io.HEIGHT_EXTENSIONS)})")
  return images


def load_samples(samples: Sequence[Any], crop: int | None = None, anchor: str = "center",
                 max_images: int | None = None) -> list[TestImage]:
  """Test images of dataset samples (gdc_jax.data.Sample), in order: the one dataset loader.

  Used by :func:`load_split` and by training-time validation
  (gdc_jax.data.eval_set). Heights are already in gray levels; each is
  cropped (:func:`crop_origin`) and quantized by :func:`make_test_image`.
  Samples with no relief pixel in the crop, or a flat one, are skipped with a warning;
  `max_images` counts the images kept.
  """
  from gdc_jax import data  # pylint: disable=g-import-not-at-top  (grain is heavy)

  images = []
  for sample in samples:
    if max_images and len(images) >= max_images:
      break
    height, mask = data.read_sample(sample)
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
  from gdc_jax import data  # pylint: disable=g-import-not-at-top  (grain is heavy)

  manifest = data.load_manifest(dataset_dir)
  samples = manifest.split(split)
  if part:
    samples = tuple(s for s in samples if s.id.startswith(f"{part}/"))
  if not samples:
    where = f" of part {part!r}" if part else ""
    raise ValueError(f"{manifest.root}: no sample in split {split!r}{where}")
  images = load_samples(samples, crop, anchor, max_images)
  if not images:
    raise ValueError(f"{manifest.root}: no {split!r} sample has relief pixels")
  return images


def split_exists(dataset_dir: str | os.PathLike, split: str) -> bool:
  """Whether the dataset has at least one sample in `split`."""
  from gdc_jax import data  # pylint: disable=g-import-not-at-top

  return bool(data.load_manifest(dataset_dir, check_files=False).split(split))


# ----------------------------------------------------------------------------
# Methods


RestoreFn = Callable[..., np.ndarray]  # (h_g, mask[, bits=b]) -> ĥ


@dataclasses.dataclass(frozen=True)
class Method:
  """A restoration method: restore(h_g [H, W], mask [H, W] bool) -> ĥ float32 [H, W].

  Deeper test images (:func:`degrade`, bits b ≠ 8) call restore(h_g, mask,
  bits=b) with h_g in b-bit levels, and ĥ is expected in the same levels.

  jitted: the method compiles per input shape, so :func:`evaluate` runs it
  once on the first image before timing. info: what it is (params, path),
  for the report.
  """

  name: str
  restore: RestoreFn
  jitted: bool = False
  info: Mapping[str, Any] = dataclasses.field(default_factory=dict)
  cache_dir: str | None = None  # keep each ĥ (and its seconds) here: see :func:`_restore_timed`


def parse_named_path(spec: str) -> tuple[str, str]:
  """'name=path' → (name, path); a bare path is named by its last component."""
  if "=" in spec:
    name, path = spec.split("=", 1)
    if not name or not path:
      raise ValueError(f"checkpoint {spec!r}: expected name=path")
    return name, path
  return Path(spec.rstrip("/")).name, spec


def checkpoint_method(name: str, path: str | os.PathLike, tile: int | None = None,
                      batch_size: int | None = None, ensemble: bool = False,
                      refine: bool = False, jpeg_projection: bool = True) -> Method:
  """A trained GDCNet (model dir or training workdir) as a method: ĥ = h_g + Φ(h_g), tiled.

  ensemble: Φ averaged over the 8 flips and rotations (inference.restore).
  refine: then the cell refinement at the weight of the model's table for
  the image's bits (gdc_jax.refine_weight; none where it has no entry).
  jpeg_projection: on a JPEG condition, project onto the quantization table
  of its quality (gdc_jax.jpeg.quantization_table), as `gdc restore` does
  with the file's table.
  """
  from gdc_jax import checkpoint  # pylint: disable=g-import-not-at-top
  from gdc_jax import inference  # pylint: disable=g-import-not-at-top

  params, config, metadata = checkpoint.load_model(path)
  kwargs = {"ensemble": True} if ensemble else {}
  if tile:
    kwargs["tile"] = int(tile)
  if batch_size:
    kwargs["batch_size"] = int(batch_size)

  refine_weight = functools.cache(lambda bits: gdc_jax.refine_weight(path, bits))  # read once

  def restore(gray, mask, bits=8, jpeg_quality=0):
    weight = refine_weight(bits) if refine else 0.0
    table = None
    if jpeg_quality and jpeg_projection:
      from gdc_jax import jpeg  # pylint: disable=g-import-not-at-top  (Pillow)
      table = jpeg.quantization_table(jpeg_quality)
    return np.asarray(inference.restore(gray, params, config, mask=mask, bits=bits,
                                        refine_weight=weight, jpeg_table=table, **kwargs),
                      np.float32)

  info = {"checkpoint": str(path), "width": config.width, "depth": config.depth,
          "architecture": config.architecture, "bounded": config.bounded, "ensemble": ensemble,
          "refine": refine, "jpeg_projection": jpeg_projection,
          **{k: v for k, v in metadata.items() if k == "loss"}}
  return Method(name=name, restore=restore, jitted=True, info=info)


def baseline_method(name: str, params: Mapping[str, Any] | None = None) -> Method:
  """A registered baseline with fixed parameters (tuned ones, see :func:`tune_baselines`)."""
  baseline = baselines.get_baseline(name)
  params = dict(params or {})

  def restore(gray, mask, bits=8, jpeg_quality=0):  # pylint: disable=unused-argument
    return baselines.run_baseline(name, gray, mask, **params)  # levels of any step, any input

  jitted = baseline.fn in (baselines.box_smoother, baselines.box_tv)
  return Method(name=name, restore=restore, jitted=jitted, info={"params": params})


def _tuning_source(images: Sequence[TestImage], source: str) -> dict[str, Any]:
  """What a tuning was done on (cache key): source description, image names and shapes."""
  return {"source": source, "images": [im.name for im in images],
          "shapes": [list(im.truth.shape) for im in images]}


def tune_baselines(names: Sequence[str], val_images: Sequence[TestImage], metric: str = "psnr",
                   cache_path: str | os.PathLike | None = None, source: str = "",
                   grids: Mapping[str, Mapping[str, Sequence[Any]]] | None = None
                   ) -> dict[str, dict[str, Any]]:
  """Tuned parameters per baseline, by :func:`gdc_jax.baselines.tune` on VALIDATION images.

  Args:
    names: registered baselines.
    val_images: validation images (a dataset's val split; never the test set).
    metric: the tuning metric, a key of baselines.METRICS ('psnr', 'normal', ...).
    cache_path: JSON file of earlier tunings; an entry is reused when its
      metric and validation images (names, shapes, source) are the same, and
      new tunings are written back.
    source: a description of the validation set (dataset dir and split).
    grids: per baseline, a grid to search instead of its registry grid (e.g.
      baselines.JPEG_GRIDS for JPEG'd inputs, whose errors exceed a level).

  Returns:
    name -> {"params": dict, "metric": str, "val_score": float, "tuned_on": dict,
             "grid_size": int}.
  """
  cache = {}
  if cache_path is not None and Path(cache_path).is_file():
    cache = io.read_json(cache_path)
  pairs = [(im.gray, im.truth, im.mask) for im in val_images]
  grids = dict(grids or {})
  out = {}
  for name in names:
    baseline = baselines.get_baseline(name)
    grid = grids.get(name)
    tuned_on = dict(_tuning_source(val_images, source),
                    **({"grid": {k: list(v) for k, v in grid.items()}} if grid else {}))
    entry = cache.get(name)
    if entry and entry.get("metric") == metric and entry.get("tuned_on") == tuned_on:
      out[name] = entry
      continue
    if not baseline.grid:
      out[name] = {"params": dict(baseline.defaults), "metric": metric, "val_score": None,
                   "tuned_on": tuned_on, "grid_size": 1}
      continue
    if not pairs:
      raise ValueError(f"baseline {name!r} needs validation images to be tuned")
    start = time.perf_counter()
    best, table = baselines.tune(name, pairs, metric, grid=grid)
    score = next(row["score"] for row in table if row["params"] == best)
    logging.info("tuned %s on %d val images in %.1f s: %s (%s %.4g)", name, len(pairs),
                 time.perf_counter() - start, best, metric, score)
    out[name] = {"params": best, "metric": metric, "val_score": float(score),
                 "tuned_on": tuned_on, "grid_size": len(table)}
  if cache_path is not None:
    io.write_json(cache_path, {**cache, **out})
  return out


# ----------------------------------------------------------------------------
# Measuring


@dataclasses.dataclass
class Evaluation:
  """Per-image rows, one per (image, method), and what the close-ups need.

  rows: dicts with 'image', 'method' and :data:`METRIC_KEYS`.
  methods: method names in table order; images: image names in order.
  closeups: image name -> {method name -> restored window}, plus 'truth' and
    the window 'origin' (top, left), for the first few images.
  """

  rows: list[dict[str, Any]]
  methods: list[str]
  images: list[str]
  closeups: dict[str, dict[str, Any]]


def closeup_window(image: TestImage, side_px: int) -> tuple[int, int, int]:
  """(top, left, side) of the square window where the 8-bit normal error is worst.

  The score of a window is the mean 8-bit face angle (terraces show where
  the slope is small compared with one level per pixel) over windows whose
  faces are at least 90 % valid; the side is capped by the image size.
  """
  h, w = image.truth.shape
  side = int(min(side_px, h, w))
  angles = np.asarray(metrics.face_angles_deg(image.gray, image.truth), np.float64).mean(-1)
  valid = np.asarray(geometry.face_grid_mask(image.mask)).all(-1).astype(np.float64)
  angles = np.where(valid > 0, angles, 0.0)
  fside = max(side - 1, 1)
  score = ndimage.uniform_filter(angles, fside, mode="constant")
  cover = ndimage.uniform_filter(valid, fside, mode="constant")
  # uniform_filter centres its box: the window with top-left (i, j) is centred at i + fside // 2.
  lo = fside // 2
  fh, fw = angles.shape
  score = score[lo:lo + fh - fside + 1, lo:lo + fw - fside + 1]
  cover = cover[lo:lo + fh - fside + 1, lo:lo + fw - fside + 1]
  if score.size == 0:
    return 0, 0, side
  score = np.where(cover >= 0.9 * cover.max(), score, -np.inf)
  top, left = np.unravel_index(int(np.argmax(score)), score.shape)
  return int(top), int(left), side


def _cache_path(method: Method, image: TestImage) -> Path:
  """<cache_dir>/<method>-<sha1 of the method's info, h_g and the mask>.npz."""
  digest = hashlib.sha1(json.dumps(dict(method.info), sort_keys=True, default=str).encode())
  digest.update(np.ascontiguousarray(image.gray, np.float32).tobytes())
  digest.update(np.ascontiguousarray(image.mask, bool).tobytes())
  digest.update(repr(image.gray.shape).encode())
  return Path(method.cache_dir) / f"{_safe_name(method.name)}-{digest.hexdigest()}.npz"


def _restore_timed(method: Method, image: TestImage, warm: set) -> tuple[np.ndarray, float]:
  """(ĥ, wall seconds) of one method on one image; a jitted method is compiled off the clock.

  With method.cache_dir, an ĥ computed before for the same method info and
  input is read back with the seconds it took then (slow baselines at 1024²
  run once per test set, not once per report).
  """
  path = _cache_path(method, image) if method.cache_dir else None
  if path is not None and path.is_file():
    with np.load(path) as cached:
      return cached["restored"].astype(np.float32), float(cached["seconds"])
  kwargs = {"bits": image.bits} if image.bits != 8 else {}  # 8 bits: any (gray, mask) method
  if image.jpeg_quality:
    kwargs["jpeg_quality"] = image.jpeg_quality
  if method.jitted and (method.name, image.gray.shape) not in warm:
    method.restore(image.gray, image.mask, **kwargs)  # compile outside the clock
    warm.add((method.name, image.gray.shape))
  start = time.perf_counter()
  restored = np.asarray(method.restore(image.gray, image.mask, **kwargs), np.float32)
  seconds = time.perf_counter() - start
  if path is not None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with io.atomic_output(path) as tmp:
      with open(tmp, "wb") as f:
        np.savez(f, restored=restored, seconds=seconds)
  return restored, seconds


def evaluate(images: Sequence[TestImage], methods: Sequence[Method], num_closeups: int = 4,
             closeup_px: int = 96, progress: bool = False) -> Evaluation:
  """Restores every image with every method and measures it (see module docstring).

  The 8-bit input (method '8bit') is added first if not among `methods`.
  """
  methods = list(methods)
  if INPUT_METHOD not in [m.name for m in methods]:
    methods.insert(0, baseline_method(INPUT_METHOD))
  names = [m.name for m in methods]
  if len(set(names)) != len(names):
    raise ValueError(f"method names must be unique, got {names}")
  if not images:
    raise ValueError("no test image to evaluate on")
  rows, closeups = [], {}
  warm = set()
  iterator = list(enumerate(images))
  if progress:
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top
    iterator = tqdm(iterator, desc="evaluate", unit="image")
  for index, image in iterator:
    # Restored in the input's levels; measured (and shown) in 8-bit gray levels (degrade).
    measured = dataclasses.replace(image, truth=image.in_gray_levels(image.truth),
                                   gray=image.in_gray_levels(image.gray), bits=8)
    window = closeup_window(measured, closeup_px) if index < num_closeups else None
    if window is not None:
      top, left, side = window
      cut = lambda a: np.asarray(a)[top:top + side, left:left + side]
      closeups[image.name] = {"origin": (top, left), "truth": cut(measured.truth),
                              "mask": cut(image.mask), "methods": {}}
    for method in methods:
      restored, seconds = _restore_timed(method, image, warm)
      if restored.shape != image.truth.shape:
        raise ValueError(f"method {method.name!r} returned shape {restored.shape} for "
                         f"{image.name} of shape {image.truth.shape}")
      restored = image.in_gray_levels(restored)
      row = {"image": image.name, "method": method.name}
      row.update(metrics.evaluate_pair(restored, measured.truth, image.mask))
      row["seconds"] = seconds
      rows.append(row)
      if window is not None:
        closeups[image.name]["methods"][method.name] = cut(restored)
  return Evaluation(rows=rows, methods=names, images=[im.name for im in images],
                    closeups=closeups)


def summarize(evaluation: Evaluation) -> list[dict[str, Any]]:
  """One row per method: the mean over images of each metric, plus 'images' (count)."""
  out = []
  for name in evaluation.methods:
    rows = [r for r in evaluation.rows if r["method"] == name]
    summary = {"method": name, "images": len(rows)}
    for key in METRIC_KEYS:
      summary[key] = float(np.mean([r[key] for r in rows]))
    out.append(summary)
  return out


def best_method(summary: Sequence[Mapping[str, Any]], exclude: Sequence[str] = (),
                key: str = "psnr_db") -> Mapping[str, Any] | None:
  """The summary row with the highest `key` (lowest for the angle metrics), others excluded."""
  candidates = [row for row in summary if row["method"] not in exclude]
  if not candidates:
    return None
  sign = 1.0 if key == "psnr_db" else -1.0
  return max(candidates, key=lambda row: sign * row[key])


# ----------------------------------------------------------------------------
# Tables


def format_cell(value: float, key: str) -> str:
  """A table cell: 2 decimals (3 significant digits for seconds, 1 decimal for max angles)."""
  if value is None or (isinstance(value, float) and math.isnan(value)):
    return "–"
  if math.isinf(value):
    return "inf"
  if key == "seconds":
    return f"{value:.4f}"
  return f"{value:.1f}" if key == "max_deg" else f"{value:.2f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
  """A GitHub Markdown table from a header and rows of cell strings."""
  lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
  return "\n".join(lines) + "\n"


def summary_markdown(summary: Sequence[Mapping[str, Any]],
                     labels: Mapping[str, str] | None = None) -> str:
  """Average table: rows = methods, columns PSNR / capped mean / mean / max / bad % / s."""
  labels = labels or {}
  header = ["method"] + [METRIC_TITLES[k] for k in METRIC_KEYS]
  rows = [[labels.get(r["method"], r["method"])] + [format_cell(r[k], k) for k in METRIC_KEYS]
          for r in summary]
  return markdown_table(header, rows)


def per_image_markdown(evaluation: Evaluation, labels: Mapping[str, str] | None = None) -> str:
  """The paper's Tables 1–2 layout: rows = images, columns = methods.

  Table 1: PSNR (dB), with an average PSNR and an average time row.
  Table 2: max / capped-mean normal error (degrees).
  """
  labels = labels or {}
  cell = {(r["image"], r["method"]): r for r in evaluation.rows}
  header = ["image"] + [labels.get(m, m) for m in evaluation.methods]
  means = {m: {k: np.mean([cell[(i, m)][k] for i in evaluation.images]) for k in METRIC_KEYS}
           for m in evaluation.methods}
  psnr_rows = [[i] + [format_cell(cell[(i, m)]["psnr_db"], "psnr_db") for m in evaluation.methods]
               for i in evaluation.images]
  psnr_rows.append(["**Avg PSNR**"] + [format_cell(means[m]["psnr_db"], "psnr_db")
                                       for m in evaluation.methods])
  psnr_rows.append(["**Avg time (s)**"] + [format_cell(means[m]["seconds"], "seconds")
                                           for m in evaluation.methods])
  normal_rows = [[i] + [f"{cell[(i, m)]['max_deg']:.0f}/{cell[(i, m)]['capped_mean_deg']:.1f}"
                        for m in evaluation.methods] for i in evaluation.images]
  normal_rows.append(["**Avg**"] + [f"{means[m]['max_deg']:.0f}/{means[m]['capped_mean_deg']:.1f}"
                                    for m in evaluation.methods])
  return ("PSNR of each method (dB; Table 1 layout)\n\n" + markdown_table(header, psnr_rows)
          + "\nNormal errors of each method, maximum/capped mean (degrees; Table 2 layout)\n\n"
          + markdown_table(header, normal_rows))


# ----------------------------------------------------------------------------
# Figures


def pyplot():
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  return plt


def plot_psnr_histogram(path: str | os.PathLike, evaluation: Evaluation,
                        labels: Mapping[str, str] | None = None, title: str = "") -> None:
  """The paper's Fig. 7: PSNR of each method on each test image (grouped bars),
  above the distribution of per-image PSNR per method (step histograms)."""
  plt = pyplot()
  labels = labels or {}
  cell = {(r["image"], r["method"]): r["psnr_db"] for r in evaluation.rows}
  n_img, n_met = len(evaluation.images), len(evaluation.methods)
  values = np.array([[cell[(i, m)] for i in evaluation.images] for m in evaluation.methods])
  finite = values[np.isfinite(values)]
  lo = float(finite.min()) - 1.0 if finite.size else 0.0
  hi = float(finite.max()) + 1.0 if finite.size else 1.0
  width_in = max(6.0, 0.25 * n_img * max(n_met, 2))
  fig, (ax_bar, ax_hist) = plt.subplots(2, 1, figsize=(width_in, 7))
  bar_w = 0.8 / n_met
  x = np.arange(n_img)
  for k, name in enumerate(evaluation.methods):
    ax_bar.bar(x + (k - (n_met - 1) / 2) * bar_w, np.minimum(values[k], hi) - lo, bar_w,
               bottom=lo, label=labels.get(name, name))
    ax_hist.hist(np.clip(values[k], lo, hi), bins=max(5, min(20, n_img)), range=(lo, hi),
                 histtype="step", linewidth=1.5, label=labels.get(name, name))
  ax_bar.set_xticks(x)
  ax_bar.set_xticklabels([str(k + 1) for k in range(n_img)])
  ax_bar.set_xlabel("test image")
  ax_bar.set_ylabel("PSNR (dB)")
  ax_bar.set_ylim(lo, hi)
  ax_bar.set_title(title or "PSNR over the test set of each method")
  ax_hist.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
  ax_hist.set_xlabel("PSNR (dB)")
  ax_hist.set_ylabel("images")
  fig.tight_layout()
  io.write_figure(path, fig)
  plt.close(fig)


def render_closeup(path: str | os.PathLike, closeup: Mapping[str, Any], image_name: str,
                   labels: Mapping[str, str] | None = None, row_metrics=None) -> None:
  """Lit renderings (gdc_jax.shading) of one close-up: truth, then each method."""
  plt = pyplot()
  labels = labels or {}
  panels = [("truth", closeup["truth"])] + list(closeup["methods"].items())
  ncols = min(len(panels), CLOSEUP_COLUMNS)
  nrows = -(-len(panels) // ncols)
  fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 3.2 * nrows), squeeze=False)
  for ax in axes.flat[len(panels):]:
    ax.set_axis_off()
  for ax, (name, height) in zip(axes.flat, panels):
    lit = shading.to_uint8(shading.shade(height, mask=closeup["mask"]))
    ax.imshow(lit, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    title = labels.get(name, name)
    if row_metrics and name in row_metrics:
      row = row_metrics[name]
      title += f"\n{row['psnr_db']:.2f} dB, {row['capped_mean_deg']:.1f}°"
    ax.set_title(title, fontsize=8)
    ax.set_axis_off()
  top, left = closeup["origin"]
  side = closeup["truth"].shape[0]
  fig.suptitle(f"{image_name}: close-up {side}×{closeup['truth'].shape[1]} px at (row {top}, "
               f"col {left}), lit at {shading.DEFAULT_ELEVATION_DEG:.0f}° elevation; "
               "PSNR / capped-mean error of the whole image", fontsize=9)
  fig.tight_layout()
  io.write_figure(path, fig)
  plt.close(fig)


def _safe_name(name: str) -> str:
  return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


# ----------------------------------------------------------------------------
# Report


def write_report(evaluation: Evaluation, out_dir: str | os.PathLike,
                 labels: Mapping[str, str] | None = None, title: str = "",
                 methods_info: Mapping[str, Any] | None = None) -> dict[str, Any]:
  """Writes the tables and figures of one evaluation under `out_dir`.

  Files: summary.md / summary.csv (averages), per_image.md (Tables 1–2
  layout) / per_image.csv (one row per image and method), psnr_histogram.png
  (Fig. 7), closeups/<image>.png (lit renderings), methods.json.

  Returns {"summary": rows, "files": [paths]}.
  """
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  summary = summarize(evaluation)
  files = []

  def put(name, writer, *args, **kwargs):
    path = out_dir / name
    writer(path, *args, **kwargs)
    files.append(path)

  put("summary.csv", io.write_csv, summary, ["method", "images", *METRIC_KEYS])
  put("per_image.csv", io.write_csv, evaluation.rows, ["image", "method", *METRIC_KEYS])
  heading = f"# {title}\n\n" if title else ""
  put("summary.md", io.write_text,
      heading + f"Averages over {len(evaluation.images)} test images.\n\n"
      + summary_markdown(summary, labels))
  put("per_image.md", io.write_text, heading + per_image_markdown(evaluation, labels))
  put("psnr_histogram.png", plot_psnr_histogram, evaluation, labels=labels, title=title)
  if methods_info is not None:
    put("methods.json", io.write_json, dict(methods_info))
  cell = {(r["image"], r["method"]): r for r in evaluation.rows}
  if evaluation.closeups:
    (out_dir / "closeups").mkdir(exist_ok=True)
  for image_name, closeup in evaluation.closeups.items():
    row_metrics = {m: cell[(image_name, m)] for m in evaluation.methods}
    put(f"closeups/{_safe_name(image_name)}.png", render_closeup, closeup, image_name,
        labels=labels, row_metrics=row_metrics)
  return {"summary": summary, "files": files}


def run(images: Sequence[TestImage], methods: Sequence[Method], out_dir: str | os.PathLike,
        num_closeups: int = 4, closeup_px: int = 96, labels: Mapping[str, str] | None = None,
        title: str = "", progress: bool = False) -> dict[str, Any]:
  """:func:`evaluate` then :func:`write_report`; returns the report dict plus 'evaluation'."""
  evaluation = evaluate(images, methods, num_closeups=num_closeups, closeup_px=closeup_px,
                        progress=progress)
  info = {m.name: dict(m.info) for m in methods}
  report = write_report(evaluation, out_dir, labels=labels, title=title, methods_info=info)
  report["evaluation"] = evaluation
  return report


def baseline_methods(names: Sequence[str], *, tune: bool = True,
                     val_images: Sequence[TestImage] = (), metric: str = "psnr",
                     cache_path: str | os.PathLike | None = None,
                     source: str = "",
                     grids: Mapping[str, Mapping[str, Sequence[Any]]] | None = None
                     ) -> list[Method]:
  """Baseline methods with parameters tuned on validation images (or registry defaults).

  grids: per baseline, a grid to search instead of its own (tune_baselines).

  Baselines that cannot run here (BM3D without its package) are skipped with
  a warning.
  """
  runnable = []
  for name in names:
    if baselines.get_baseline(name).available():
      runnable.append(name)
    else:
      logging.warning("baseline %s is not available here; skipped", name)
  if tune:
    tuned = tune_baselines(runnable, val_images, metric, cache_path, source, grids)
    return [baseline_method(n, tuned[n]["params"]) for n in runnable]
  return [baseline_method(n, baselines.get_baseline(n).defaults) for n in runnable]
