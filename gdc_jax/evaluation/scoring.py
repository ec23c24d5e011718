"""Scoring: every method on every test image, per-image metrics and their aggregation.

Per image and method :func:`evaluate` measures, over the valid pixels / faces
(:mod:`gdc_jax.core.metrics`):
  psnr_db          10·log10(255² / MSE)
  capped_mean_deg  the paper's mean normal error (Eq. 9: θ if θ < 10°, else 90°)
  mean_deg         the plain mean face angle θ
  max_deg          the largest θ
  bad_percent      faces with θ ≥ 10°
  seconds          wall time of the restoration (jitted methods are compiled on
                   the first image before the clock starts)
and :func:`summarize` aggregates them per method with gdc_jax.core.metrics.aggregate,
the one aggregation training's validation also uses (PSNR of the mean MSE,
means over images of the others; None where not finite). Restored maps may be cached
per method and image (Method.cache_dir), so a rerun scores without restoring.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
import time
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import ndimage

from gdc_jax.core import geometry
from gdc_jax.core import metrics
from gdc_jax.evaluation import comparators
from gdc_jax.files import atomic
from gdc_jax.files import datasets

INPUT_METHOD = "8bit"
METRIC_KEYS = ("psnr_db", "capped_mean_deg", "mean_deg", "max_deg", "bad_percent", "seconds")
METRIC_TITLES = {
    "psnr_db": "PSNR (dB)",
    "capped_mean_deg": "capped mean (°)",
    "mean_deg": "mean (°)",
    "max_deg": "max (°)",
    "bad_percent": "bad faces (%)",
    "seconds": "s / image",
}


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


def closeup_window(image: datasets.TestImage, side_px: int) -> tuple[int, int, int]:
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


def _cache_path(method: comparators.Method, image: datasets.TestImage) -> Path:
  """<cache_dir>/<method>-<sha1 of the method's info, h_g and the mask>.npz."""
  digest = hashlib.sha1(json.dumps(dict(method.info), sort_keys=True, default=str).encode())
  digest.update(np.ascontiguousarray(image.gray, np.float32).tobytes())
  digest.update(np.ascontiguousarray(image.mask, bool).tobytes())
  digest.update(repr(image.gray.shape).encode())
  return Path(method.cache_dir) / f"{safe_name(method.name)}-{digest.hexdigest()}.npz"


def _restore_timed(method: comparators.Method, image: datasets.TestImage, warm: set) -> tuple[np.ndarray, float]:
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
    with atomic.atomic_output(path) as tmp:
      with open(tmp, "wb") as f:
        np.savez(f, restored=restored, seconds=seconds)
  return restored, seconds


def evaluate(images: Sequence[datasets.TestImage], methods: Sequence[comparators.Method], num_closeups: int = 4,
             closeup_px: int = 96, progress: bool = False) -> Evaluation:
  """Restores every image with every method and measures it (see module docstring).

  The 8-bit input (method '8bit') is added first if not among `methods`.
  """
  methods = list(methods)
  if INPUT_METHOD not in [m.name for m in methods]:
    methods.insert(0, comparators.baseline_method(INPUT_METHOD))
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
  """One row per method: metrics.aggregate of its images' rows over METRIC_KEYS, plus 'images'.

  psnr_db is the PSNR of the mean MSE over images, the others are means over
  images (max_deg: of the per-image maxima); None where not finite.
  """
  out = []
  for name in evaluation.methods:
    rows = [r for r in evaluation.rows if r["method"] == name]
    out.append({"method": name, "images": len(rows), **metrics.aggregate(rows, METRIC_KEYS)})
  return out


def best_method(summary: Sequence[Mapping[str, Any]], exclude: Sequence[str] = (),
                key: str = "psnr_db") -> Mapping[str, Any] | None:
  """The summary row with the highest `key` (lowest for the angle metrics), others excluded.

  A None value (not finite, see metrics.aggregate) ranks last.
  """
  candidates = [row for row in summary if row["method"] not in exclude]
  if not candidates:
    return None
  sign = 1.0 if key == "psnr_db" else -1.0
  return max(candidates,
             key=lambda row: -np.inf if row[key] is None else sign * row[key])

def safe_name(name: str) -> str:
  """`name` as a file name: every character but letters, digits, '-', '_' and '.' becomes '_'."""
  return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
