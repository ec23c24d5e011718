"""A tiny dataset in the data_gen manifest format, and a micro training config.

Used by test_data.py and test_train.py so they do not depend on data_gen.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gdc_jax.files import formats
from gdc_jax.core import quantize


def relief(resolution: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
  """A smooth relief: Gaussian bumps inside a disc, 0 outside. (height, mask bool)."""
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[0:resolution, 0:resolution].astype(np.float64)
  height = np.zeros((resolution, resolution))
  for _ in range(4):
    cy, cx = rng.uniform(0.3, 0.7, 2) * resolution
    sigma = rng.uniform(0.08, 0.2) * resolution
    height += rng.uniform(20, 60) * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2))
  centre = resolution / 2 + rng.uniform(-4, 4, 2)
  mask = (x - centre[1]) ** 2 + (y - centre[0]) ** 2 < (0.3 * resolution) ** 2
  height = np.where(mask, height + 30.0, 0.0)
  return height.astype(np.float32), mask


def make_dataset(root: Path, resolution: int = 64, splits=("train",) * 4 + ("val",) * 2,
                 seed: int = 0) -> Path:
  """Writes manifest.json and the sample files under `root`; returns `root`."""
  root = Path(root)
  samples = []
  for i, split in enumerate(splits):
    sid = f"s{i:05d}_v00"
    folder = root / "samples" / sid
    folder.mkdir(parents=True, exist_ok=True)
    height, mask = relief(resolution, seed + i)
    formats.write_exr(folder / "height.exr", height)
    formats.write_png(folder / "gray.png", quantize.to_uint(height))
    formats.write_png(folder / "mask.png", (mask * 255).astype(np.uint8))
    formats.write_json(folder / "record.json", {"id": sid})
    rel = f"samples/{sid}"
    samples.append({"id": sid, "scene": i, "view": 0, "split": split,
                    "height": f"{rel}/height.exr", "gray": f"{rel}/gray.png",
                    "mask": f"{rel}/mask.png", "record": f"{rel}/record.json"})
  formats.write_json(root / "manifest.json",
                {"format": "gdc_jax.dataset/1", "resolution": resolution, "samples": samples})
  return root


def micro_config(dataset_dir, **overrides):
  """The tiny config shrunk further for unit tests (width 8, depth 2, 32 px patches)."""
  from experiments.configs import tiny  # pylint: disable=g-import-not-at-top

  config = tiny.get_config()
  config.dataset_dir = str(dataset_dir)
  config.width = 8
  config.depth = 2
  config.patch = 32
  config.batch = 4
  config.steps = 8
  config.warmup_steps = 1
  config.eval_every = 4
  config.log_every = 2
  config.eval_crop = 32
  config.eval_batch = 2
  config.eval_max_images = 2
  config.data_threads = 2
  config.progress_bar = False
  for key, value in overrides.items():
    setattr(config, key, value)
  return config
