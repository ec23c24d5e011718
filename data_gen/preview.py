"""A picture of generated reliefs: shaded float heights beside their 8-bit versions.

Shading is gdc_jax.surfaces.shading.shade (Lambertian + Blinn–Phong on
gdc_jax.core.geometry.normals, a low, grazing light from the upper left), so the
terraces ("false contours") of the 8-bit heights show as they do in
`gdc restore --preview`. The zoom is centred on the relief's mask centroid
(gdc_jax.files.datasets.crop_origin, anchor "center").
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from gdc_jax.files import datasets
from gdc_jax.core import geometry
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.surfaces import shading


def relief_z_scale(height_gray: np.ndarray, slope: float = 1.0) -> float:
  """z scale that maps the 90th-percentile relief slope (gray levels per pixel) to `slope`."""
  fx, fy = geometry.forward_differences(np.asarray(height_gray, np.float32))
  magnitude = np.hypot(np.asarray(fx), np.asarray(fy))
  magnitude = magnitude[magnitude > 0]
  return slope / float(np.percentile(magnitude, 90)) if magnitude.size else 1.0


def pick_samples(dataset_dir: str | Path, count: int = 3) -> list[tuple[Path, dict]]:
  """The first `count` manifest entries of a dataset, as (dataset_dir, entry) pairs."""
  manifest = formats.read_json(Path(dataset_dir) / datasets.MANIFEST)
  return [(Path(dataset_dir), entry) for entry in manifest["samples"][:count]]


def write_preview(samples: Sequence[tuple[Path, dict]], out_png: str | Path,
                  crop: int | None = None) -> None:
  """Writes a grid, one row per (dataset_dir, manifest entry): shaded float relief,
  8-bit relief, and both zoomed on a `crop`² window (default a quarter of the side).
  """
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top

  fig, axes = plt.subplots(len(samples), 4, figsize=(16, 4 * len(samples)), squeeze=False)
  for row, (dataset_dir, entry) in zip(axes, samples):
    sid = entry["id"]
    height = formats.read_height(Path(dataset_dir) / entry["height"])
    gray = pictures.read_raster(Path(dataset_dir) / entry["gray"]).astype(np.float32)
    side = crop or max(height.shape[0] // 4, 16)
    y0, x0 = datasets.crop_origin(height > 0, side, anchor="center")
    zoom = (slice(y0, y0 + side), slice(x0, x0 + side))
    z = relief_z_scale(height)
    panels = [(height, f"{sid} float32"), (gray, "8-bit"),
              (height[zoom], f"float32, zoom {side}²"), (gray[zoom], f"8-bit, zoom {side}²")]
    for ax, (panel, title) in zip(row, panels):
      ax.imshow(shading.shade(panel, z_scale=z), cmap="gray", vmin=0, vmax=1,
                interpolation="nearest")
      ax.set_title(title)
      ax.axis("off")
  fig.tight_layout()
  fig.canvas.draw()
  rgba = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
  plt.close(fig)
  formats.write_png(out_png, rgba)
