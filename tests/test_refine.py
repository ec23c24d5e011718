"""The cell refinement after the network: baselines.box_refine, inference and the per-depth table."""

import json
from pathlib import Path
import subprocess
import sys

import jax
import numpy as np
import pytest

import gdc_jax
from gdc_jax.files import input_policy
from gdc_jax.restoration import model_folder
from gdc_jax.restoration import pipeline
from gdc_jax.restoration import registry
from gdc_jax.restoration import refine
from gdc_jax.restoration import checkpoint
from gdc_jax.apps import cli
from gdc_jax.restoration import inference
from gdc_jax.core import metrics
from gdc_jax.core import models
from gdc_jax.core import quantize

from experiments import tune_refine
import tiny_dataset

REPO = Path(__file__).resolve().parents[1]


def _bowl(bits: int, side: int = 48):
  """A smooth paraboloid in b-bit levels (truth, levels): 4-bit terraces are several pixels wide."""
  y, x = np.mgrid[0:side, 0:side] / (side - 1.0)
  truth = quantize.max_level(bits) * (0.15 + 0.7 * ((x - 0.4) ** 2 + (y - 0.55) ** 2))
  return truth, quantize.quantize(truth, bits)


def test_box_refine_of_the_staircase_bends_the_flats_and_stays_in_the_cell():
  truth, levels = _bowl(4)
  refined = refine.box_refine(levels, levels, weight=0.1, iterations=1000)
  assert np.all(np.abs(refined - levels) <= 0.5 + 1e-6)  # in the cell (ties at ±½ allowed)
  peak = quantize.max_level(4)
  assert metrics.psnr(refined, truth, peak=peak) > metrics.psnr(levels, truth, peak=peak) + 3.0
  assert (metrics.normal_errors(refined, truth)["capped_mean_deg"]
          < 0.5 * metrics.normal_errors(levels, truth)["capped_mean_deg"])


def test_box_refine_with_a_large_weight_keeps_the_start_and_clips_it_into_the_cell():
  truth, levels = _bowl(6)
  start = levels + np.clip(truth - levels, -0.4, 0.4)
  kept = refine.box_refine(start, levels, weight=1e6, iterations=50)
  np.testing.assert_allclose(kept, start, atol=1e-3)
  outside = refine.box_refine(levels + 0.9, levels, weight=1e6, iterations=0,
                                 half_width_gray=0.25)
  np.testing.assert_allclose(outside, levels + 0.25, atol=1e-6)


def test_box_refine_keeps_invalid_pixels_and_refuses_bad_arguments():
  _, levels = _bowl(4, side=24)
  mask = np.ones(levels.shape, bool)
  mask[:, :5] = False
  start = np.where(mask, levels, np.nan)
  out = refine.box_refine(start, levels, mask, weight=0.1)
  assert np.array_equal(out[~mask], levels[~mask]) and np.isfinite(out).all()
  with pytest.raises(ValueError, match="restored has shape"):
    refine.box_refine(levels[:-1], levels)
  with pytest.raises(ValueError, match="weight must be >= 0"):
    refine.box_refine(levels, levels, weight=-1.0)
  with pytest.raises(ValueError, match="unknown box energy"):
    refine.box_refine(levels, levels, energy="membrane")


def _untrained(tmp_path, bound=models.RESIDUAL_BOUND):
  """A width-4 depth-1 model saved under tmp_path (zero output convolution: Φ = 0, ĥ = h_g)."""
  config = models.ModelConfig(width=4, depth=1, residual_bound=bound)
  params = models.init_params(models.make_model(config), jax.random.key(0), patch=8)
  checkpoint.save_model(tmp_path / "model", params, config, {})
  return tmp_path / "model", params, config


def _levels(levels, bits):
  return input_policy.GrayInput(levels, None, False, bits)


def test_restore_with_a_refine_weight_refines_consistently_and_zero_changes_nothing(tmp_path):
  model, params, config = _untrained(tmp_path)
  truth, levels = _bowl(4)
  plain = inference.tiled_restore(levels, params, config, bits=4)
  restored, record = pipeline.restore(_levels(levels, 4), model=model, refine=0.0)
  np.testing.assert_array_equal(restored, plain)
  assert record.refine_weight == 0.0 and record.bits == 4
  refined, record = pipeline.restore(_levels(np.stack([levels, levels]), 4), model=model,
                                     refine=0.1)
  assert record.refine_weight == 0.1
  assert refined.shape == (2,) + levels.shape and refined.dtype == np.float32
  assert np.array_equal(np.round(refined[1]), levels)
  peak = quantize.max_level(4)
  assert metrics.psnr(refined[0], truth, peak=peak) > metrics.psnr(plain, truth, peak=peak) + 2.0
  with pytest.raises(ValueError, match="refine must be 'auto', 'off' or a weight >= 0"):
    pipeline.restore(_levels(levels, 4), model=model, refine=-0.5)


def test_restore_refuses_to_refine_a_jpeg_bound_model(tmp_path):
  model, _, _ = _untrained(tmp_path, bound=1.5)
  with pytest.raises(ValueError, match="needs a rounding model"):
    pipeline.restore(_levels(np.zeros((8, 8)), 8), model=model, refine=0.1)


def test_refine_weight_reads_the_models_table(tmp_path):
  assert model_folder.table_refine_weight(tmp_path, 4) == 0.0  # no table: no refinement
  (tmp_path / model_folder.REFINE_JSON).write_text(json.dumps({"weights": {"4": 0.3, "8": 0.0}}))
  assert model_folder.table_refine_weight(tmp_path, 4) == 0.3
  assert (model_folder.table_refine_weight(tmp_path, 5) == 0.0
          and model_folder.table_refine_weight(tmp_path, 8) == 0.0)
  (tmp_path / model_folder.REFINE_JSON).write_text("[1, 2]")
  with pytest.raises(model_folder.CheckpointError, match="not a refinement table"):
    model_folder.table_refine_weight(tmp_path, 4)


def test_the_shipped_tables_refine_only_where_val_said_so():
  for name in registry.SHIPPED_MODELS:
    table = registry.model_dir(name) / model_folder.REFINE_JSON
    if not table.is_file():
      continue
    data = json.loads(table.read_text())
    assert model_folder.table_refine_weight(table.parent, 8) == 0.0  # the 8-bit path is the network's
    for bits, weight in data["weights"].items():
      rows = data["val"][bits]
      assert weight == tune_refine.choose(rows, data["psnr_tolerance_db"]), (name, bits)


def test_choose_keeps_psnr_and_buys_normals():
  rows = [{"weight": None, "psnr_db": 50.0, "capped_mean_deg": 10.0},
          {"weight": 10.0, "psnr_db": 50.1, "capped_mean_deg": 9.0},
          {"weight": 1.0, "psnr_db": 49.8, "capped_mean_deg": 5.0},  # costs 0.2 dB: not taken
          {"weight": 3.0, "psnr_db": 49.95, "capped_mean_deg": 8.0},  # within 0.1 dB
          {"weight": 30.0, "psnr_db": 50.2, "capped_mean_deg": 10.5}]  # worse normals
  assert tune_refine.choose(rows) == 3.0
  assert tune_refine.choose(rows, tolerance_db=0.0) == 10.0
  assert tune_refine.choose(rows, tolerance_db=0.5) == 1.0
  assert tune_refine.choose(rows[:1] + rows[2:3]) == 0.0
  assert tune_refine.choose(rows[:1] + rows[4:]) == 0.0


def test_tune_refine_main_writes_a_table(tmp_path):
  data = tiny_dataset.make_dataset(tmp_path / "data", resolution=32)
  model, _, _ = _untrained(tmp_path)
  proc = subprocess.run(
      [sys.executable, "-m", "experiments.tune_refine", f"--checkpoint={model}",
       f"--dataset_dir={data}", "--bits=4", "--grid=1,0.1", "--iterations=100",
       f"--out={tmp_path / 'out'}"], cwd=REPO, capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert "4 bits: network" in proc.stdout
  table = json.loads((tmp_path / "out" / model_folder.REFINE_JSON).read_text())
  assert set(table["weights"]) == {"4"} and len(table["val"]["4"]) == 3
  assert table["weights"]["4"] in (0.0, 1.0, 0.1)
  assert not list((tmp_path / "out").glob("*.tmp"))


def test_cli_refine_flag_values():
  assert registry.resolve_refine("off", registry.model_dir("default"), 4) == 0.0
  assert registry.resolve_refine("0.5", registry.model_dir("default"), 8) == 0.5
  assert registry.resolve_refine("auto", registry.model_dir("default"), 8) == 0.0
  with pytest.raises(SystemExit):
    cli.main(["restore", "in.png", "-o", "out.png", "--refine", "-1"])
  with pytest.raises(SystemExit):
    cli.main(["restore", "in.png", "-o", "out.png", "--refine", "smooth"])


def test_the_one_call_api_refines_4bit_data_by_the_shipped_table_and_names_bad_choices():
  truth, levels = _bowl(4)
  auto = gdc_jax.restore(levels, bits=4)  # "bitdepth" with its 4-bit λ
  off = gdc_jax.restore(levels, bits=4, refine="off")
  assert model_folder.table_refine_weight(registry.model_dir("bitdepth"), 4) > 0
  assert not np.allclose(auto, off) and np.array_equal(np.round(auto), levels)
  with pytest.raises(ValueError, match="refine must be 'auto', 'off' or a weight"):
    gdc_jax.restore(levels, bits=4, refine="smooth")
