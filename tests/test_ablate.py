"""Tests of the loss ablation (experiments.recipes.ablation, experiments/ablate_losses.py) with a micro config.

One micro run (width 8, depth 2, 2 steps per loss, 40-48 px images) of the
paper's four losses and one registered by the test (ABS_HEIGHT) is shared by
the tests of this module; it takes well under a minute on 2 CPU cores.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import ablation_micro
from experiments.configs import ablation_tiny
from experiments.configs import unet_losses
from experiments.recipes import ablation
from gdc_jax.core import losses
from gdc_jax.core import models
from gdc_jax.evaluation import baselines
from gdc_jax.restoration import checkpoint
from gdc_jax.files import datasets
from gdc_jax.evaluation import comparators
from gdc_jax.files import formats
import tiny_dataset

# The tests of the micro run are slow (four trainings): .ci/run runs them (-m slow).
slow = pytest.mark.slow


BASELINE_ROWS = ["8bit", "gaussian", "box"]
ABS_HEIGHT = "abs_height"  # a loss of the test's own, registered for the micro run
MICRO_LOSSES = (*ablation.LOSSES, ABS_HEIGHT)


def abs_height_loss(residual_pred, gray, truth, mask=None):
  """mean |h_o − (h_g + Φ(h_g))| over the valid pixels (gray levels): Eq. 5 with |·| for ‖·‖²."""
  err = jnp.abs(truth - gray - residual_pred)
  if mask is None:
    return jnp.mean(err)
  valid = jnp.asarray(mask, err.dtype)
  return jnp.sum(err * valid) / jnp.maximum(jnp.sum(valid), 1.0)


@pytest.fixture(scope="module")
def micro_run(tmp_path_factory):
  with pytest.MonkeyPatch.context() as patch:
    patch.setitem(losses.LOSSES, ABS_HEIGHT, abs_height_loss)
    yield _micro_run(tmp_path_factory)


def _micro_run(tmp_path_factory):
  root = tmp_path_factory.mktemp("ablation")
  dataset = tiny_dataset.make_dataset(root / "dataset", resolution=48,
                                      splits=("train",) * 4 + ("val",) * 2 + ("test",) * 2)
  ood = root / "heightmaps"
  ood.mkdir()
  height = tiny_dataset.relief(40, 11)[0] * 7.0 + 100.0
  height[:2, :2] = np.nan  # no data
  formats.write_height(ood / "a.npy", height)
  formats.write_height(ood / "b.exr", tiny_dataset.relief(40, 12)[0])
  config = ablation_micro.get_config()
  config.dataset_dir = str(dataset)
  config.ablation.ood_dir = str(ood)
  config.losses = MICRO_LOSSES
  workdir = root / "work"
  return ablation.run_ablation(config, workdir), workdir, config


@slow
def test_ablation_writes_every_table_and_figure(micro_run):
  results, workdir, _ = micro_run
  for name in ("report.md", "ablation.csv", "training.csv", "training_curves.png",
               "results.json", comparators.TUNED_PARAMS_JSON):
    assert (workdir / name).is_file(), name
  for key in ("in_domain", "out_of_domain"):
    folder = workdir / f"eval_{key}"
    for name in ("summary.md", "summary.csv", "per_image.md", "per_image.csv",
                 "psnr_histogram.png"):
      assert (folder / name).is_file(), f"{folder.name}/{name}"
    assert list((folder / "closeups").glob("*.png")), f"{folder.name} has no close-up"
  assert [s["key"] for s in results["sets"]] == ["in_domain", "out_of_domain"]


@slow
def test_tables_have_a_row_per_loss_and_baseline(micro_run):
  results, workdir, _ = micro_run
  rows = formats.read_csv(workdir / "ablation.csv")
  for key in ("in_domain", "out_of_domain"):
    methods = [r["method"] for r in rows if r["test_set"] == key]
    assert methods == BASELINE_ROWS + list(MICRO_LOSSES), key
    for row in rows:
      assert np.isfinite(float(row["psnr_db"])) and float(row["images"]) == 2
  training = formats.read_csv(workdir / "training.csv")
  assert [r["loss"] for r in training] == list(MICRO_LOSSES)
  report = results["report_text"]
  assert report == (workdir / "report.md").read_text()
  for label in ablation.method_labels(MICRO_LOSSES, False).values():
    assert report.count(f"| {label} |") == 3  # training table + two test sets
  for header in ("PSNR (dB)", "capped mean (°)", "mean (°)", "max (°)", "bad faces (%)"):
    assert header in report
  assert "in-domain: test split" in report and "out-of-domain" in report
  assert "**Left out:** nothing." in report and results["left_out"] == []
  assert "**What this run can" in report and ablation.LARGER_RUN_STUDY in report


@slow
def test_only_the_normal_loss_is_bounded(micro_run):
  _, workdir, _ = micro_run
  for loss in MICRO_LOSSES:
    model_config, metadata = checkpoint.load_model_config(workdir / "runs" / loss)
    assert model_config.bounded == (loss == "normal"), loss
    assert metadata["loss"] == loss


@slow
def test_bound_all_and_loss_configs(micro_run):
  _, _, config = micro_run
  assert ablation.is_bounded("height", True) and not ablation.is_bounded("height", False)
  derived = ablation.loss_config(config, "gradient", "/data/x")
  assert (derived.loss, derived.bounded, derived.dataset_dir) == ("gradient", False, "/data/x")
  assert config.loss == "normal"  # the shared config is untouched
  assert "unbounded" in ablation.method_labels(["height"], False)["height"]
  assert "unbounded" not in ablation.method_labels(["height"], True)["height"]


@slow
def test_a_registered_loss_of_your_own_is_trained_and_reported(micro_run):
  results, workdir, _ = micro_run
  trained = results["training"][ABS_HEIGHT]
  assert trained["workdir"] == str(workdir / "runs" / ABS_HEIGHT) and not trained["bounded"]
  assert np.isfinite(trained["best"]["psnr_db"])
  assert checkpoint.load_model_config(workdir / "runs" / ABS_HEIGHT)[1]["loss"] == ABS_HEIGHT
  for entry in results["sets"]:
    assert ABS_HEIGHT in [row["method"] for row in entry["summary"]], entry["key"]
  report = results["report_text"]
  assert report.count(f"| {ABS_HEIGHT}, unbounded |") == 3  # training table + two test sets
  assert "unbounded as in the paper, abs_height unbounded." in report


def test_config_losses_take_any_registered_loss_or_weighted_spec(monkeypatch):
  monkeypatch.setitem(losses.LOSSES, ABS_HEIGHT, abs_height_loss)
  ablation.check_losses(("normal", ABS_HEIGHT, "normal+0.01*laplacian", f"0.5*{ABS_HEIGHT}"))
  assert ablation.run_name("normal+0.01*laplacian") == "normal_0.01_laplacian"
  with pytest.raises(ValueError, match="'normal' is given twice"):
    ablation.check_losses(("normal", "height", "normal"))
  monkeypatch.setitem(losses.LOSSES, "normal_height", abs_height_loss)
  with pytest.raises(ValueError, match="would train in one folder, runs/normal_height"):
    ablation.check_losses(("normal+height", "normal_height"))
  with pytest.raises(ValueError, match="name at least one loss"):
    ablation.check_losses(())


def test_an_unknown_loss_is_refused_naming_it_and_the_registered_ones(tmp_path, monkeypatch):
  monkeypatch.setitem(losses.LOSSES, ABS_HEIGHT, abs_height_loss)
  config = ablation_micro.get_config()
  config.dataset_dir = str(tmp_path / "dataset")  # never read: refused first
  config.losses = ("normal", "robust_normal")
  with pytest.raises(ValueError) as refused:
    ablation.run_ablation(config, tmp_path / "work")
  message = str(refused.value)
  assert message.startswith("config.losses = ('normal', 'robust_normal'): unknown loss "
                            "'robust_normal'; choose one of")
  for registered in (*ablation.LOSSES, ABS_HEIGHT):
    assert repr(registered) in message, registered
  assert "register it in gdc_jax.core.losses.LOSSES" in message
  assert not (tmp_path / "work").exists()  # nothing trained, nothing made


def test_the_main_takes_a_registered_loss_and_refuses_an_unknown_one(monkeypatch):
  from experiments import ablate_losses  # pylint: disable=g-import-not-at-top  (absl flags)
  from gdc_jax import errors  # pylint: disable=g-import-not-at-top

  monkeypatch.setitem(losses.LOSSES, ABS_HEIGHT, abs_height_loss)
  config = ablation_micro.get_config()
  config.losses = ("normal", ABS_HEIGHT, "normal+0.01*laplacian")
  ablate_losses.check_config(config)
  config.losses = ("normal", "abs_heigth")
  with pytest.raises(errors.ConfigError, match="unknown loss 'abs_heigth'; choose one of"):
    ablate_losses.check_config(config)


def test_ood_dir_resolution(tmp_path):
  assert ablation.resolve_ood_dir("") is None
  assert ablation.resolve_ood_dir(str(tmp_path)) == tmp_path
  with pytest.raises(ValueError, match="experiments.ablate_losses"):
    ablation.resolve_ood_dir(ablation.OOD_AUTO)  # the library computes no workspace path
  with pytest.raises(FileNotFoundError):
    ablation.resolve_ood_dir(str(tmp_path / "missing"))


def test_an_empty_dataset_dir_is_a_clear_error(tmp_path):
  config = ablation_micro.get_config()
  with pytest.raises(datasets.DatasetError, match="config.dataset_dir is empty"):
    ablation.run_ablation(config, tmp_path)


def _summary(psnr: dict) -> list[dict]:
  return [{"method": m, "psnr_db": v} for m, v in psnr.items()]


def test_the_report_says_what_a_small_run_cannot_show():
  config = ablation_micro.get_config()
  sets = [{"key": "in_domain", "summary": _summary(
      {"8bit": 60.5, "height": 60.6, "laplacian": 60.9, "gradient": 61.4, "normal": 57.4})}]
  text = ablation.scope_paragraph(config, sets)
  assert text.startswith("**What this run can and cannot show.** At most 2 steps per loss")
  assert "not which loss is best" in text
  assert ("in-domain PSNR ranks them L3 gradient > L2 Laplacian > L1 height > normal (normal "
          "below the 8-bit input)") in text
  assert "normal > L1 height > L3 gradient > L2 Laplacian" in text  # the paper's
  assert ablation.LARGER_RUN in text and ablation.LARGER_RUN_STUDY in text
  as_the_paper = [{"key": "in_domain", "summary": _summary(
      {"8bit": 58.9, "height": 67.6, "laplacian": 58.4 + 0.6, "gradient": 66.1, "normal": 69.0})}]
  text = ablation.scope_paragraph(config, as_the_paper)
  assert text.startswith("**What this run can show.**") and "as the paper does" in text


def test_the_report_names_what_it_left_out_and_why(tmp_path, monkeypatch):
  dataset = tiny_dataset.make_dataset(tmp_path / "dataset", resolution=32)  # train and val only
  config = ablation_micro.get_config()
  config.ablation.baselines = ("bm3d", "box")
  monkeypatch.setitem(baselines.BASELINES, "bm3d", dataclasses.replace(
      baselines.BASELINES["bm3d"], available=lambda: False))  # as without the bm3d package
  notes = ablation.left_out_notes(config, dataset, "../shared/data/heightmaps does not exist")
  assert notes == [
      "the out-of-domain test set (real height maps), because ../shared/data/heightmaps does not "
      "exist",
      "the baseline bm3d (BM3D (bm3d package)), which cannot run here (pip install "
      "'gdc_jax[baselines]')",
      "the 'test' split, which the dataset lacks: the in-domain set is the val split, which "
      "also early-stopped training"]
  assert ablation.left_out_notes(config, dataset)[0].endswith(
      "because config.ablation.ood_dir is '' (no folder given)")


def test_the_main_says_why_auto_finds_no_out_of_domain_set(tmp_path):
  from experiments import ablate_losses  # pylint: disable=g-import-not-at-top  (absl flags)

  missing = tmp_path / "heightmaps"
  assert "heightmaps does not exist" in ablate_losses.no_ood_reason(ablation.OOD_AUTO, missing)
  missing.mkdir()
  assert ablate_losses.no_ood_reason(ablation.OOD_AUTO, missing) == ""
  assert ablate_losses.no_ood_reason("") == ""  # the recipe says why itself


def test_the_reports_name_the_trained_architecture():
  assert models.describe(ablation_tiny.get_config()).startswith("GDCNet width ")
  unet = models.describe(unet_losses.get_config())
  assert unet.startswith("UNet widths (16, 32") and "GDCNet" not in unet
  dilated = {"architecture": "dilated", "width": 32, "depth": 8, "dilations": (1, 2)}
  assert models.describe(dilated) == "GDCNet (dilated) width 32, depth 8, dilations [1, 2]"
