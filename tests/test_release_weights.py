"""The shipped weights load through the public API and beat the 8-bit input."""

from pathlib import Path

import numpy as np

from data_gen import dataset as data_gen_dataset
from gdc_jax import checkpoint, data, inference, metrics, models

WEIGHTS = Path(__file__).resolve().parents[1] / "gdc_jax" / "weights" / "default"


def test_shipped_weights_restore_a_generated_relief_better_than_8bit(tmp_path):
  params, config, metadata = checkpoint.load_model(WEIGHTS)
  assert isinstance(config, models.ModelConfig) and config.bounded
  size_mb = sum(p.stat().st_size for p in WEIGHTS.rglob("*") if p.is_file()) / 2**20
  assert size_mb < 20, f"shipped weights take {size_mb:.1f} MB"

  # A fresh procedural relief (a seed the release data did not use).
  gen = data_gen_dataset.GenConfig.from_preset("defaults", num_scenes=1, views=1, resolution=128,
                                               spp=4, test_scenes=0, seed=987)
  data_gen_dataset.generate_dataset(gen, tmp_path, progress=False)
  (sample,) = data.load_manifest(tmp_path).samples
  truth, mask = data.read_sample(sample)
  gray = np.round(truth)
  restored = inference.restore(gray.astype(np.uint8), params, config)
  assert np.array_equal(np.round(restored), gray), "bounded model must re-quantize to its input"
  before = metrics.evaluate_pair(gray, truth, mask)
  after = metrics.evaluate_pair(restored, truth, mask)
  assert after["psnr_db"] > before["psnr_db"] + 0.5, (before, after, metadata)
  assert after["capped_mean_deg"] < before["capped_mean_deg"], (before, after)
