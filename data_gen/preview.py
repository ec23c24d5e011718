"""A picture of generated reliefs: shaded float heights beside their 8-bit versions.

Shading is Lambertian on gdc_jax.geometry.normals with a low, grazing light,
so that the terraces ("false contours") of the 8-bit heights show:

  I = max(0, n · l),  l = (cos θ cos φ, cos θ sin φ, sin θ),  θ = elevation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from gdc_jax import geometry
from gdc_jax import io as gio


def relief_z_scale(height_gray: np.ndarray, slope: float = 1.0) -> float:
  """z scale that maps the 90th-percentile relief slope (gray levels per pixel) to `slope`."""
  fx, fy = geometry.forward_differences(np.asarray(height_gray, np.float32))
  magnitude = np.hypot(np.asarray(fx), np.asarray(fy))
  magnitude = magnitude[magnitude > 0]
  return slope / float(np.percentile(magnitude, 90)) if magnitude.size else 1.0


def shade(height_gray: np.ndarray, elevation_deg: float = 25.0, azimuth_deg: float = 135.0,
          z_scale: float = 1.0) -> np.ndarray:
  """Lambertian shading of a height map, [H − 1, W − 1] float in [0, 1]."""
  theta, phi = np.radians(elevation_deg), np.radians(azimuth_deg)
  light = np.array([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)])
  n = np.asarray(geometry.normals(np.asarray(height_gray, np.float32), z_scale))
  return np.clip(n @ light, 0.0, 1.0)


def pick_samples(dataset_dir: str | Path, count: int = 3) -> list[tuple[Path, dict]]:
  """The first `count` manifest entries of a dataset, as (dataset_dir, entry) pairs."""
  manifest = gio.read_json(Path(dataset_dir) / "manifest.json")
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
    height = gio.read_height(Path(dataset_dir) / entry["height"])
    gray = gio.read_raster(Path(dataset_dir) / entry["gray"]).astype(np.float32)
    side = crop or max(height.shape[0] // 4, 16)
    ys, xs = np.nonzero(height > 0)
    cy, cx = (int(np.median(ys)), int(np.median(xs))) if len(ys) else (height.shape[0] // 2,) * 2
    y0 = int(np.clip(cy - side // 2, 0, height.shape[0] - side))
    x0 = int(np.clip(cx - side // 2, 0, height.shape[1] - side))
    zoom = (slice(y0, y0 + side), slice(x0, x0 + side))
    z = relief_z_scale(height)
    panels = [(shade(height, z_scale=z), f"{sid} float32"), (shade(gray, z_scale=z), "8-bit"),
              (shade(height[zoom], z_scale=z), f"float32, zoom {side}²"),
              (shade(gray[zoom], z_scale=z), f"8-bit, zoom {side}²")]
    for ax, (image, title) in zip(row, panels):
      ax.imshow(image, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
      ax.set_title(title)
      ax.axis("off")
  fig.tight_layout()
  fig.canvas.draw()
  rgba = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
  plt.close(fig)
  gio.write_png(out_png, rgba)
