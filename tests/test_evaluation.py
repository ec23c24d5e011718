"""Tests of gdc_jax.evaluation and experiments/evaluate.py (tiny maps, ~15 s in all)."""

import subprocess
from pathlib import Path
import sys

import jax
import numpy as np
import pytest

from gdc_jax.evaluation import baselines
from gdc_jax.restoration import checkpoint
from gdc_jax.files import datasets
from gdc_jax.evaluation import testsets
from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import scoring
from gdc_jax.evaluation import reports
from gdc_jax.files import formats
from gdc_jax.core import metrics
from gdc_jax.core import models
from gdc_jax.core import quantize

REPO = Path(__file__).resolve().parents[1]


def smooth_map(size=40, seed=0, lo=-3.0, hi=7.0):
  """A smooth float map in arbitrary units (mapped to [0, 255] by the loader)."""
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[0:size, 0:size] / size
  h = np.sin(2.0 * x + rng.uniform(0, 3)) + np.cos(1.5 * y + rng.uniform(0, 3)) + x * y
  return (lo + (hi - lo) * (h - h.min()) / (h.max() - h.min())).astype(np.float32)


@pytest.fixture
def npy_folder(tmp_path):
  folder = tmp_path / "maps"
  folder.mkdir()
  for k in range(2):
    formats.write_height(folder / f"map{k}.npy", smooth_map(seed=k))
  return folder


def test_normalize_height_maps_valid_pixels_linearly_and_masks_nan():
  height = np.array([[1.0, 2.0], [np.nan, 3.0]], np.float32)
  mapped, mask = datasets.normalize_height(height)
  np.testing.assert_array_equal(mask, [[True, True], [False, True]])
  np.testing.assert_allclose(mapped, [[0.0, 127.5], [0.0, 255.0]])


def test_normalize_height_refuses_flat_and_empty_maps():
  with pytest.raises(ValueError, match="flat"):
    datasets.normalize_height(np.full((3, 3), 5.0))
  with pytest.raises(ValueError, match="no finite"):
    datasets.normalize_height(np.full((3, 3), np.nan))


def test_make_test_image_quantizes_and_crops():
  truth = np.linspace(0, 255, 64 * 64, dtype=np.float32).reshape(64, 64)
  image = datasets.make_test_image("a", truth, crop=16)
  np.testing.assert_array_equal(image.truth, truth[:16, :16])
  np.testing.assert_array_equal(image.gray, np.round(truth[:16, :16]))
  mask = np.zeros((64, 64), bool)
  mask[40:60, 30:50] = True
  centred = datasets.make_test_image("b", truth, mask, crop=16, anchor="center")
  assert centred.mask.all()  # centred on the mask's centroid (50, 40)
  np.testing.assert_array_equal(centred.truth, truth[42:58, 32:48])
  assert datasets.make_test_image("c", truth, mask, crop=16, anchor="top-left") is None
  # a flat relief (a render whose mesh gave no usable normals): nothing to measure
  assert datasets.make_test_image("d", np.zeros((64, 64), np.float32), mask) is None


def test_load_folder_reads_every_height_format_alike(tmp_path):
  height = smooth_map(32, seed=3, lo=0.0, hi=200.0)
  height[0, :4] = np.nan
  formats.write_height(tmp_path / "a.npy", height)
  formats.write_height(tmp_path / "b.exr", height)
  formats.write_height(tmp_path / "c.tif", height)
  formats.write_height(tmp_path / "d.png", np.nan_to_num(height))  # 16-bit: no NaN
  formats.write_png(tmp_path / "e.png", quantize.to_uint(np.nan_to_num(height)))  # 8-bit: skipped
  images = {im.name: im for im in testsets.load_folder(tmp_path)}
  assert sorted(images) == ["a", "b", "c", "d"]
  for name in "bc":
    np.testing.assert_array_equal(images[name].truth, images["a"].truth)
    np.testing.assert_array_equal(images[name].mask, images["a"].mask)
  assert not images["a"].mask[0, :4].any() and images["a"].mask.sum() == 32 * 32 - 4
  assert images["d"].mask.all()
  # The 16-bit PNG holds heights to 1/257 level; NaNs became 0 (the new minimum).
  valid = images["a"].mask
  d = images["d"].truth
  assert d.max() == pytest.approx(255.0) and d.min() == 0.0
  np.testing.assert_allclose(d[valid] / 255.0 * 200.0, np.nan_to_num(height)[valid], atol=0.01)
  assert len(testsets.load_folder(tmp_path, max_images=2)) == 2


def test_identity_method_gives_the_8bit_psnr(npy_folder):
  images = testsets.load_folder(npy_folder)
  result = scoring.evaluate(images, [], num_closeups=0)
  assert result.methods == ["8bit"] and result.images == ["map0", "map1"]
  for row, image in zip(result.rows, images):
    gray = np.round(image.truth)
    assert row["psnr_db"] == pytest.approx(metrics.psnr(gray, image.truth), abs=1e-9)
    assert row["capped_mean_deg"] == pytest.approx(
        metrics.normal_errors(gray, image.truth)["capped_mean_deg"], abs=1e-6)
    # 40² map spanning 0..255: uniform rounding error, MSE ≈ 1/12, PSNR ≈ 58.9 dB.
    assert 58.0 < row["psnr_db"] < 60.0
  summary = scoring.summarize(result)
  # The mean of per-image PSNRs (metrics.aggregate, the paper's 'Avg'), as training's validation.
  assert summary[0]["psnr_db"] == pytest.approx(np.mean([r["psnr_db"] for r in result.rows]))


def test_a_cached_method_runs_once_per_image_and_reports_its_first_seconds(tmp_path, npy_folder):
  images = testsets.load_folder(npy_folder)
  calls = []

  def smooth(gray, mask):
    calls.append(gray.shape)
    return gray + 0.25

  method = comparators.Method("plus", smooth, info={"params": {"add": 0.25}},
                             cache_dir=str(tmp_path / "cache"))
  first = scoring.evaluate(images, [method], num_closeups=1)
  again = scoring.evaluate(images, [method], num_closeups=1)
  assert len(calls) == len(images)  # the second evaluation read every ĥ back
  plus = lambda e: [r for r in e.rows if r["method"] == "plus"]  # pylint: disable=unnecessary-lambda-assignment
  assert plus(again) == plus(first)  # seconds included
  other = comparators.Method("plus", smooth, info={"params": {"add": 0.5}},
                            cache_dir=str(tmp_path / "cache"))
  scoring.evaluate(images, [other], num_closeups=0)
  assert len(calls) == 2 * len(images)  # other params: another cache entry
  assert not [p for p in (tmp_path / "cache").iterdir() if p.name.startswith(".")]


def test_a_deeper_condition_is_restored_in_its_levels_and_measured_in_gray_levels(npy_folder):
  images = [testsets.degrade(im, bits=10) for im in testsets.load_folder(npy_folder)]
  seen = []

  def plane_fit(gray, mask, bits=8):  # a method told the depth: here it only records it
    seen.append((bits, float(gray.max())))
    return gray

  result = scoring.evaluate(images, [comparators.Method("id10", plane_fit)], num_closeups=1)
  assert {b for b, _ in seen} == {10} and max(top for _, top in seen) > 255  # 0..1023 levels
  for row in result.rows:  # 10-bit rounding: MSE (255/1023)²/12 gray levels², 12.04 dB above 8 bits
    assert 70.0 < row["psnr_db"] < 72.0
  eight = scoring.evaluate(testsets.load_folder(npy_folder), [], num_closeups=0)
  assert np.mean([r["capped_mean_deg"] for r in result.rows if r["method"] == "8bit"]) < \
      np.mean([r["capped_mean_deg"] for r in eight.rows])  # the same surface, finer steps
  with pytest.raises(ValueError, match="already degraded"):
    testsets.degrade(images[0], bits=12)


def test_a_jpeg_condition_decodes_the_8bit_levels_and_refuses_other_depths(npy_folder):
  image = testsets.load_folder(npy_folder)[0]
  jpeg75 = testsets.degrade(image, jpeg_quality=75)
  assert jpeg75.jpeg_quality == 75 and jpeg75.bits == 8
  assert np.array_equal(jpeg75.truth, image.truth) and not np.array_equal(jpeg75.gray, image.gray)
  assert np.array_equal(jpeg75.gray, np.round(jpeg75.gray))  # decoded 8-bit levels
  assert metrics.psnr(jpeg75.gray, image.truth) < metrics.psnr(image.gray, image.truth)
  assert testsets.condition_label(8, 75) == "8-bit JPEG q75"
  with pytest.raises(ValueError, match="JPEG is 8-bit"):
    testsets.degrade(image, bits=10, jpeg_quality=75)
  with pytest.raises(ValueError, match="jpeg_quality = 101"):
    testsets.degrade(image, jpeg_quality=101)


def test_untrained_checkpoint_restores_the_input(tmp_path, npy_folder):
  config = models.ModelConfig(width=4, depth=1, bounded=True)
  params = models.init_params(models.make_model(config), jax.random.key(0), patch=8)
  checkpoint.save_model(tmp_path / "model", params, config, {"loss": "normal"})
  method = comparators.checkpoint_method("untrained", tmp_path / "model")
  assert method.info["loss"] == "normal" and method.jitted
  images = testsets.load_folder(npy_folder)
  result = scoring.evaluate(images, [method], num_closeups=0)
  by = {(r["image"], r["method"]): r for r in result.rows}
  for image in result.images:  # zero output convolution: Φ = 0, ĥ = h_g
    assert by[(image, "untrained")]["psnr_db"] == pytest.approx(by[(image, "8bit")]["psnr_db"])


def test_parse_named_path():
  assert comparators.parse_named_path("normal=runs/a") == ("normal", "runs/a")
  assert comparators.parse_named_path("runs/tiny/") == ("tiny", "runs/tiny/")
  with pytest.raises(ValueError):
    comparators.parse_named_path("=runs/a")


def test_tune_baselines_caches_and_reuses(tmp_path, npy_folder, monkeypatch):
  val = testsets.load_folder(npy_folder)
  cache = tmp_path / "tuned.json"
  tuned = comparators.tune_baselines(["gaussian", "box"], val, "psnr", cache, source="v")
  assert tuned["gaussian"]["params"]["sigma_px"] in baselines.BASELINES["gaussian"].grid["sigma_px"]
  assert tuned["box"]["val_score"] is None  # no grid: defaults
  monkeypatch.setattr(baselines, "tune", lambda *a, **k: pytest.fail("re-tuned a cached baseline"))
  again = comparators.tune_baselines(["gaussian"], val, "psnr", cache, source="v")
  assert again["gaussian"] == tuned["gaussian"]
  assert set(formats.read_json(cache)) == {"gaussian", "box"}


def test_a_jpeg_grid_is_searched_and_keys_its_own_cache_entry(tmp_path, npy_folder):
  val = [testsets.degrade(im, jpeg_quality=60) for im in testsets.load_folder(npy_folder)]
  cache = tmp_path / "tuned.json"
  grid = {"gaussian": {"sigma_px": (2.5, 3.0)}}
  wide = comparators.tune_baselines(["gaussian"], val, "psnr", cache, source="v", grids=grid)
  assert wide["gaussian"]["params"]["sigma_px"] in (2.5, 3.0) and wide["gaussian"]["grid_size"] == 2
  plain = comparators.tune_baselines(["gaussian"], val, "psnr", cache, source="v")
  assert plain["gaussian"]["grid_size"] == len(baselines.BASELINES["gaussian"].grid["sigma_px"])
  assert set(baselines.JPEG_GRIDS) <= set(baselines.BASELINES)


def test_a_tuned_value_on_the_grid_edge_is_recorded_and_a_changed_grid_retunes(
    tmp_path, npy_folder, caplog):
  val = testsets.load_folder(npy_folder)
  cache = tmp_path / "tuned.json"
  edge = comparators.tune_baselines(["gaussian"], val, "psnr", cache, source="v",
                                    grids={"gaussian": {"sigma_px": (2.5, 3.0)}})["gaussian"]
  assert edge["on_grid_edge"] == ["sigma_px"] and "edge of the grid" in caplog.text
  assert edge["tuned_on"]["grid"] == {"sigma_px": [2.5, 3.0]}
  assert comparators.grid_edges({"a": 2, "b": 1}, {"a": (1, 2, 3), "b": (1,)}) == []
  assert comparators.grid_edges({"a": 3}, {"a": (1, 2, 3)}) == ["a"]
  plain = comparators.tune_baselines(["gaussian"], val, "psnr", cache, source="v")["gaussian"]
  assert plain["tuned_on"]["grid"]["sigma_px"] == list(baselines.BASELINES["gaussian"].grid["sigma_px"])


def test_the_shipped_grids_reach_past_the_values_chosen_before():
  """BM3D σ 0.6 and NL-means patch 7, chosen at 512² and 1024² (issue 26), are inside the grids."""
  bm3d, nlm = baselines.BASELINES["bm3d"].grid, baselines.BASELINES["nlm"].grid
  assert not comparators.grid_edges({"sigma_gray": 0.6}, bm3d)
  assert not comparators.grid_edges({"h_gray": 0.6, "patch_size": 7}, nlm)


def test_report_writes_tables_and_figures(tmp_path, npy_folder):
  images = testsets.load_folder(npy_folder, crop=32)
  methods = [comparators.baseline_method("gaussian", {"sigma_px": 0.75})]
  report = reports.run(images, methods, tmp_path / "out", num_closeups=1, closeup_px=16,
                          labels={"gaussian": "Gaussian σ 0.75"})
  out = tmp_path / "out"
  for name in ("summary.md", "summary.csv", "per_image.md", "per_image.csv",
               "psnr_histogram.png", "methods.json", "closeups/map0.png"):
    assert (out / name).is_file(), name
  assert not (out / "closeups" / "map1.png").exists()
  summary = formats.read_csv(out / "summary.csv")
  assert [r["method"] for r in summary] == ["8bit", "gaussian"]
  assert set(summary[0]) == {"method", "images", *scoring.METRIC_KEYS}
  per_image = formats.read_csv(out / "per_image.csv")
  assert [(r["image"], r["method"]) for r in per_image] == [
      ("map0", "8bit"), ("map0", "gaussian"), ("map1", "8bit"), ("map1", "gaussian")]
  text = (out / "summary.md").read_text()
  assert "Gaussian σ 0.75" in text and "| 8bit |" in text
  per_image_md = (out / "per_image.md").read_text()
  assert "map1" in per_image_md and "Avg PSNR" in per_image_md
  assert len(report["files"]) == 7


def test_psnr_figure_names_every_method_in_a_legend_and_a_row(monkeypatch, tmp_path):
  methods = ["8bit", "gaussian", "normal"]
  labels = {"8bit": "8-bit input", "gaussian": "Gaussian", "normal": "normal (Eq. 4)"}
  rows = [dict(image=f"map{i}", method=m, psnr_db=58.0 + i + k, capped_mean_deg=1.0,
               mean_deg=1.0, max_deg=9.0, bad_percent=0.0, seconds=0.1)
          for i in range(3) for k, m in enumerate(methods)]
  evaluation = scoring.Evaluation(rows=rows, methods=methods, images=["map0", "map1", "map2"],
                                  closeups={})
  drawn = []
  monkeypatch.setattr(formats, "write_figure", lambda path, fig: drawn.append(fig))
  reports.plot_psnr_histogram(tmp_path / "p.png", evaluation, labels=labels)
  bars, dots = drawn[0].axes
  assert [t.get_text() for t in bars.get_legend().get_texts()] == list(labels.values())
  rows_top_down = sorted(dots.get_yticklabels(), key=lambda t: -t.get_position()[1])
  assert [t.get_text() for t in rows_top_down] == list(labels.values())  # as in the tables
  assert len(dots.collections) == len(methods)  # one dot series per method, a dot per image
  assert all(len(c.get_offsets()) == 3 for c in dots.collections)


def test_closeup_window_finds_the_terraces():
  # Left half steep (no visible terraces), right half nearly flat: 8-bit errors on the right.
  y, x = np.mgrid[0:48, 0:96].astype(np.float32)
  truth = np.where(x < 48, 5.0 * x, 240.0 + 0.05 * x + 0.03 * y)
  image = datasets.make_test_image("t", truth)
  top, left, side = scoring.closeup_window(image, 24)
  assert side == 24 and left >= 48


def test_evaluate_main_on_a_folder(tmp_path, npy_folder):
  out = tmp_path / "eval"
  proc = subprocess.run(
      [sys.executable, "-m", "experiments.evaluate", f"--folder={npy_folder}", "--crop=24",
       "--baselines=gaussian", "--notune", f"--out_dir={out}", "--closeups=1",
       "--closeup_px=16", "--bits=10"], cwd=REPO, capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert "| gaussian |" in proc.stdout
  assert "10-bit inputs" in (out / "summary.md").read_text()
  assert "| 10-bit input |" in proc.stdout  # the input row names its condition
  assert (out / "summary.csv").is_file() and (out / "psnr_histogram.png").is_file()
  assert not (out / comparators.TUNED_PARAMS_JSON).exists()


# ----------------------------------------------------------------------------
# The evaluate main checks its flags and reads every input before its first write (issue 25, §8).


def _evaluate_main(*args):
  return subprocess.run([sys.executable, "-m", "experiments.evaluate", *args], cwd=REPO,
                        capture_output=True, text=True, timeout=180)


@pytest.mark.slow
@pytest.mark.parametrize("flag, line", [
    ("--bits=0", "flag --bits=0: 0 is not an integer in the range [1, 16]"),
    ("--jpeg_quality=101", "flag --jpeg_quality=101: 101 is not an integer in the range [0, 100]"),
    ("--baselines=box,nosuch", "flag --baselines=['box', 'nosuch']: unknown baseline 'nosuch'; "
                               f"known: {', '.join(sorted(baselines.BASELINES))}"),
    ("--crop=-5", "flag --crop=-5: -5 is not a non-negative integer"),
    ("--bits=10 --jpeg_quality=75", "flags bits=10, jpeg_quality=75: JPEG inputs are 8-bit: give "
                                    "--bits 8 (the default) with --jpeg_quality")])
def test_evaluate_main_refuses_a_bad_flag_in_one_line(tmp_path, npy_folder, flag, line):
  out = tmp_path / "eval"
  proc = _evaluate_main(f"--folder={npy_folder}", "--notune", f"--out_dir={out}", *flag.split())
  assert proc.returncode == 1
  assert proc.stderr.strip().splitlines() == [f"experiments.evaluate: error: {line}"]
  assert not out.exists()


@pytest.mark.slow
def test_evaluate_main_reads_every_checkpoint_before_its_first_write(tmp_path, npy_folder):
  import tiny_dataset  # pylint: disable=g-import-not-at-top

  tune = tiny_dataset.make_dataset(tmp_path / "tune", resolution=48)
  out = tmp_path / "eval"
  out.mkdir()
  (out / "notes.txt").write_text("mine")
  proc = _evaluate_main(f"--folder={npy_folder}", "--crop=24", "--baselines=gaussian",
                        f"--tune_dataset={tune}", "--tune_crop=32",
                        f"--checkpoint=m={tmp_path / 'missing'}", f"--out_dir={out}")
  assert proc.returncode == 1, proc.stderr[-2000:]
  lines = [l for l in proc.stderr.strip().splitlines() if " evaluate.py:" not in l]  # INFO logs
  assert len(lines) == 1 and lines[0].startswith(
      f"experiments.evaluate: error: {tmp_path / 'missing'}: neither a shipped model")
  assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # no tuned_params.json
