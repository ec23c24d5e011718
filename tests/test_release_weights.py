"""The shipped weights load through the public API and beat the 8-bit input."""

from pathlib import Path

import numpy as np

from data_gen import dataset as data_gen_dataset
from gdc_jax.restoration import checkpoint
from gdc_jax.files import datasets
from gdc_jax.restoration import inference
from gdc_jax.files import formats
from gdc_jax.core import metrics
from gdc_jax.core import models

WEIGHTS = Path(__file__).resolve().parents[1] / "gdc_jax" / "weights" / "default"


def test_shipped_weights_restore_a_generated_relief_better_than_8bit(tmp_path):
  params, config, metadata = checkpoint.read_model(WEIGHTS)
  assert isinstance(config, models.ModelConfig) and config.bounded
  size_mb = sum(p.stat().st_size for p in WEIGHTS.rglob("*") if p.is_file()) / 2**20
  assert size_mb < 20, f"shipped weights take {size_mb:.1f} MB"

  # A fresh procedural relief (a seed the release data did not use).
  gen = data_gen_dataset.GenConfig.from_preset("defaults", num_scenes=1, views=1, resolution=128,
                                               spp=4, test_scenes=0, seed=987)
  data_gen_dataset.generate_dataset(gen, tmp_path, progress=False)
  (sample,) = datasets.load_manifest(tmp_path).samples
  truth, mask = datasets.read_sample(sample)
  gray = np.round(truth)
  restored = inference.tiled_restore(gray.astype(np.uint8), params, config)
  assert np.array_equal(np.round(restored), gray), "bounded model must re-quantize to its input"
  before = metrics.evaluate_pair(gray, truth, mask)
  after = metrics.evaluate_pair(restored, truth, mask)
  assert after["psnr_db"] > before["psnr_db"] + 0.5, (before, after, metadata)
  assert after["capped_mean_deg"] < before["capped_mean_deg"], (before, after)


def test_shipped_weights_beat_8bit_and_the_box_smoother_on_a_held_out_mesh(tmp_path, shared_meshes):
  """Through the public API, on a fresh relief of meshes that training never saw (split 'test').

  Scene seed 1 (homer, a lamp, a sensor part) at 128²: the previous weights
  beat the input but not the box smoother's normals here (1.17° vs 1.08°),
  the release weights beat both. On very steep, finely detailed tiny reliefs
  (seeds 4242 and 2, 8-bit capped error under 1°) both are still below the
  8-bit input (issue 13 notes).
  """
  import gdc_jax  # pylint: disable=g-import-not-at-top
  from gdc_jax.evaluation import baselines  # pylint: disable=g-import-not-at-top

  gen = data_gen_dataset.GenConfig.from_preset(
      "defaults", num_scenes=1, views=1, resolution=128, spp=4, test_scenes=1, seed=1,
      mesh_dir=str(shared_meshes), skip_bad_meshes=True)
  data_gen_dataset.generate_dataset(gen, tmp_path, progress=False)
  (sample,) = datasets.load_manifest(tmp_path).split("test")
  files = [o for o in formats.read_json(sample.record)["objects"] if o["spec"]["kind"] == "file"]
  assert files and all(o["spec"]["held_out"] for o in files)
  truth, mask = datasets.read_sample(sample)
  gray = np.round(truth).astype(np.uint8)
  restored = gdc_jax.restore(gray, mask=mask)
  assert np.array_equal(np.round(restored), gray)
  before = metrics.evaluate_pair(gray, truth, mask)
  box = metrics.evaluate_pair(baselines.run_baseline("box", gray, mask), truth, mask)
  after = metrics.evaluate_pair(restored, truth, mask)
  assert after["psnr_db"] > max(before["psnr_db"], box["psnr_db"]) + 0.5, (before, box, after)
  assert after["capped_mean_deg"] < min(before["capped_mean_deg"], box["capped_mean_deg"]), (
      before, box, after)
