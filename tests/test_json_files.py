"""Every JSON file the project writes is strict JSON (no NaN / Infinity), and its one aggregation.

The aggregation of per-image metrics (gdc_jax.core.metrics.aggregate) is the
one training's validation and the test reports share: the PSNR of a set is
the PSNR of its mean MSE, finite unless every image is exact (then None).
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gdc_jax.core import metrics
from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import reports
from gdc_jax.evaluation import testsets
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.training import train
from gdc_jax.training import train_log

import test_evaluation
import tiny_dataset

REPO = Path(__file__).resolve().parents[1]


def _refuse_constant(name):
  raise ValueError(f"non-standard JSON constant {name}")


def _bad_json_files(paths) -> list[str]:
  """'path: reason' of each file that is not strict JSON (.json) or strict JSON lines (.jsonl)."""
  bad = []
  for path in paths:
    text = Path(path).read_text(encoding="utf-8")
    try:
      if str(path).endswith(".jsonl"):
        for line in text.splitlines():
          if line.strip():
            json.loads(line, parse_constant=_refuse_constant)
      else:
        json.loads(text, parse_constant=_refuse_constant)
    except ValueError as e:
      bad.append(f"{path}: {e}")
  return bad


def _json_files_under(root: Path) -> list[Path]:
  return sorted(p for p in root.rglob("*") if p.suffix in (".json", ".jsonl") and p.is_file())


# ----------------------------------------------------------------------------
# What a run writes


def _exact_val_dataset(root: Path) -> Path:
  """The tiny dataset with its val heights rounded to whole levels: the 8-bit input is exact there."""
  root = tiny_dataset.make_dataset(root)
  for sample in formats.read_json(root / "manifest.json")["samples"]:
    if sample["split"] == "val":
      path = root / sample["height"]
      formats.write_exr(path, np.round(formats.read_exr(path)))
  return root


def test_a_training_run_and_an_evaluation_write_strict_json(tmp_path):
  dataset = _exact_val_dataset(tmp_path / "dataset")
  config = tiny_dataset.micro_config(dataset, schedule="constant", steps=2, eval_every=2,
                                     log_every=1)
  results = train.train_and_evaluate(config, str(tmp_path / "train"))
  # Every val input is exact (per-image input PSNR +inf, so the old mean-of-PSNRs gain was
  # -inf): it counts at the ceiling, and the gain is finite (and negative: Φ ≠ 0).
  final = results["final"]
  assert np.isfinite(final["psnr_db"]) and final["psnr_db"] < metrics.PSNR_CEILING_DB
  assert final["psnr_gain_db"] == pytest.approx(final["psnr_db"] - metrics.PSNR_CEILING_DB)
  assert "n/a" in train_log.validation_line(2, {**final, "psnr_gain_db": None})

  folder = tmp_path / "maps"
  folder.mkdir()
  for k in range(2):
    formats.write_height(folder / f"map{k}.npy", test_evaluation.smooth_map(seed=k))
  y, x = np.mgrid[0:40, 0:40]
  exact = datasets.make_test_image("exact", np.round(3.0 * x + 2.0 * y))  # whole levels
  images = [exact, *testsets.load_folder(folder)]
  (tmp_path / "eval").mkdir()
  methods = comparators.baseline_methods(
      ["gaussian"], tune=True, val_images=images, cache_path=tmp_path / "eval" / "tuned.json",
      grids={"gaussian": {"sigma_px": (0.5, 0.75)}})
  report = reports.run(images, methods, tmp_path / "eval" / "report", num_closeups=1,
                       closeup_px=16)
  by_method = {row["method"]: row for row in report["summary"]}
  assert report["evaluation"].rows[0]["psnr_db"] == float("inf")  # the exact image, 8-bit
  assert np.isfinite(by_method["8bit"]["psnr_db"])
  formats.write_json(tmp_path / "eval" / "summary.json", report["summary"])

  written = _json_files_under(tmp_path)
  names = {p.name for p in written}
  assert {"metrics.jsonl", "results.json", "config.json", "model.json", "tuned.json",
          "methods.json", "summary.json"} <= names, names
  assert _bad_json_files(written) == []


def test_write_json_refuses_non_finite_numbers_naming_file_and_key(tmp_path):
  path = tmp_path / "r.json"
  with pytest.raises(ValueError, match=r"r\.json: non-finite number -inf at key 'best\.psnr_gain_db'"):
    formats.write_json(path, {"best": {"psnr_gain_db": float("-inf"), "loss": 1.0}})
  with pytest.raises(ValueError, match=r"at key 'rows\[1\]'"):
    formats.write_json(path, {"rows": [1.0, np.float64("nan")]})
  assert not path.exists()
  formats.write_json(path, {"best": {"psnr_gain_db": None}})
  assert formats.read_json(path) == {"best": {"psnr_gain_db": None}}


# ----------------------------------------------------------------------------
# What the repository holds


def test_every_tracked_json_file_is_strict_json():
  listed = subprocess.run(["git", "ls-files", "-z", "--", "*.json", "*.jsonl"], cwd=REPO,
                          capture_output=True, text=True, check=True).stdout
  paths = [REPO / p for p in listed.split("\0") if p and (REPO / p).is_file()]
  assert paths
  bad = _bad_json_files(paths)
  assert not bad, "\n".join(bad)


# ----------------------------------------------------------------------------
# The aggregation


def test_the_psnr_of_a_set_is_the_mean_of_its_images_psnrs():
  truth = np.zeros((8, 8))
  rows = [metrics.evaluate_pair(truth + 1.0, truth), metrics.evaluate_pair(truth + np.sqrt(3.0), truth)]
  out = metrics.aggregate(rows)
  # MSEs 1 and 3: the paper's 'Avg' is the mean of 10·log10(255²/1) and 10·log10(255²/3).
  want = np.mean([10 * np.log10(255.0**2 / 1.0), 10 * np.log10(255.0**2 / 3.0)])
  assert out["psnr_db"] == pytest.approx(want, abs=1e-9)
  assert out["mean_deg"] == pytest.approx(np.mean([r["mean_deg"] for r in rows]))
  assert out["max_deg"] == pytest.approx(np.mean([r["max_deg"] for r in rows]))
  assert set(out) == set(rows[0])


def test_exact_images_count_at_the_ceiling_never_inf():
  truth = np.arange(16.0).reshape(4, 4)
  exact = metrics.evaluate_pair(truth, truth)
  assert exact["psnr_db"] == float("inf")  # one image: +inf, as before
  off = metrics.evaluate_pair(truth + 1.0, truth)  # MSE 1
  mixed = metrics.aggregate([exact, off])
  ceiling = 20 * np.log10(255.0 / 2.0**-16)
  assert metrics.PSNR_CEILING_DB == pytest.approx(ceiling)
  assert mixed["psnr_db"] == pytest.approx((ceiling + 10 * np.log10(255.0**2)) / 2, abs=1e-9)
  assert metrics.aggregate([exact, exact])["psnr_db"] == pytest.approx(ceiling)
  assert metrics.aggregate([{"psnr_db": 50.0, "loss": float("nan")}]) == {"psnr_db": 50.0,
                                                                          "loss": None}
  assert metrics.aggregate([{"seconds": 1.0, "image": "a"}, {"seconds": 3.0, "image": "b"}],
                           keys=["seconds"]) == {"seconds": 2.0}
  with pytest.raises(ValueError, match="no image"):
    metrics.aggregate([])
