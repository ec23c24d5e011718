"""The one-call API: gdc_jax.restore and gdc_jax.load_model with the shipped weights."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gdc_jax
from gdc_jax.restoration import registry


def _relief(side: int = 48) -> tuple[np.ndarray, np.ndarray]:
  """A smooth dome in gray levels (float truth) and its 8-bit rounding."""
  y, x = np.mgrid[0:side, 0:side] / (side - 1)
  truth = 60.0 + 120.0 * np.exp(-((x - 0.5) ** 2 + (y - 0.4) ** 2) / 0.08) + 7.3 * x
  return truth.astype(np.float32), np.round(truth).astype(np.uint8)


def test_import_does_not_import_jax():
  code = "import sys, gdc_jax; print('jax' in sys.modules)"
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
  assert out.stdout.strip() == "False"


def test_restore_array_with_shipped_weights():
  truth, gray = _relief()
  restored = gdc_jax.restore(gray)
  assert restored.shape == gray.shape and restored.dtype == np.float32
  np.testing.assert_array_equal(np.round(restored), gray)
  mse_in = np.mean((gray - truth) ** 2)
  mse_out = np.mean((restored - truth) ** 2)
  assert mse_out < 0.5 * mse_in, (mse_in, mse_out)


def test_restore_batch_equals_single_images():
  _, gray = _relief(40)
  batch = np.stack([gray, gray[::-1]])
  restored = gdc_jax.restore(batch)
  np.testing.assert_allclose(restored[1], gdc_jax.restore(gray[::-1]), atol=1e-5)


def test_load_model_is_cached_and_named():
  model = gdc_jax.load_model("default")
  assert model is gdc_jax.load_model(registry.model_dir("default"))
  assert model.config.depth >= 1
  assert gdc_jax.restore(_relief(32)[1], model=model).shape == (32, 32)


@pytest.mark.parametrize("shape, match", [
    ((32, 32, 1), r"pass gray\[\.\.\., 0\]"),
    ((2, 3, 32, 32), r"\[H, W\] or \[N, H, W\]"),
    ((32,), r"\[H, W\] or \[N, H, W\]"),
])
def test_restore_refuses_wrong_shapes(shape, match):
  with pytest.raises(ValueError, match=match):
    gdc_jax.restore(np.zeros(shape, np.uint8))


def test_restore_refuses_out_of_range_integers():
  with pytest.raises(ValueError, match="outside the 8-bit range"):
    gdc_jax.restore(np.full((32, 32), 1000, np.uint16), bits=8)
  with pytest.raises(ValueError, match="bits must be in 1..16"):
    gdc_jax.restore(np.zeros((32, 32), np.uint8), bits=17)


def test_load_model_unknown_name():
  with pytest.raises(FileNotFoundError, match="neither a shipped model"):
    gdc_jax.load_model("no-such-model")


def test_restore_ensemble_keeps_consistency_and_helps():
  truth, gray = _relief(40)
  plain = gdc_jax.restore(gray)
  ens = gdc_jax.restore(gray, ensemble=True)
  np.testing.assert_array_equal(np.round(ens), gray)
  assert not np.allclose(ens, plain)
  assert np.mean((ens - truth) ** 2) < np.mean((gray - truth) ** 2)


# ----------------------------------------------------------------------------
# Garbage in is refused, with the hint of what it most likely is (issue 25, section 6)


@pytest.mark.parametrize("channels, hint", [
    (3, r"for one RGB picture convert it to gray first \(Image.open\(path\).convert\('L'\)"),
    (4, r"for one RGBA picture .* mask=gray\[\.\.\., 3\] > 0 for its alpha"),
])
def test_restore_refuses_a_picture_with_channels(channels, hint):
  rgb = np.zeros((40, 48, channels), np.uint8)  # what np.asarray(Image.open(rgb_png)) gives
  with pytest.raises(ValueError, match=r"reads as 40 images of 48x%d pixels; " % channels) as info:
    gdc_jax.restore(rgb)
  assert re.search(hint, str(info.value)) and "restore each [H, W] alone" in str(info.value)
  assert "\n" not in str(info.value)
  assert gdc_jax.restore(rgb[..., 0]).shape == (40, 48)  # the hint works


def test_restore_refuses_floats_that_are_not_whole_levels():
  _, gray = _relief(32)
  with pytest.raises(ValueError, match=r"fractions in 0\.\.1 .*multiply by 255: "
                                       r"restore\(np\.round\(gray \* 255\)\)"):
    gdc_jax.restore(gray / 255.0)
  with pytest.raises(ValueError, match=r"multiply by 15"):
    gdc_jax.restore(gray / 255.0, bits=4)
  with pytest.raises(ValueError, match=r"not whole levels \(e\.g\. 60\.5\): already float heights, "
                                       "nothing to restore"):
    gdc_jax.restore(np.where(np.eye(32, dtype=bool), 60.5, gray.astype(np.float64)))
  np.testing.assert_array_equal(gdc_jax.restore(gray.astype(np.float32)), gdc_jax.restore(gray))


@pytest.mark.parametrize("bad, count", [(np.nan, "NaN at 3"), (np.inf, "infinite at 3"),
                                        (-np.inf, "infinite at 3")])
def test_restore_refuses_non_finite_levels_by_count(bad, count):
  gray = _relief(32)[1].astype(np.float32)
  gray[0, :3] = bad
  with pytest.raises(ValueError, match=rf"gray is {count} of its 1024 pixels: levels must be "
                                       r"finite \(.*mask=np\.isfinite\(gray\)"):
    gdc_jax.restore(gray)


def test_a_path_is_a_path_and_a_name_is_shipped(tmp_path, monkeypatch):
  """A Path spelling a shipped name is the folder; a str that is a shipped name is the shipped
  weights, also where a folder of that name exists (registry.model_dir)."""
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  from gdc_jax.restoration import checkpoint  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top

  monkeypatch.chdir(tmp_path)
  with pytest.raises(FileNotFoundError, match="^default: no such model directory or training "
                                              "workdir$"):
    registry.model_dir(Path("default"))
  config = models.ModelConfig(width=4, depth=1)
  checkpoint.save_model(tmp_path / "default", models.init_params(
      models.make_model(config), jax.random.key(0)), config)
  assert registry.model_dir(Path("default")) == tmp_path / "default"
  assert registry.model_dir("default") == registry.WEIGHTS_DIR / "default"
  assert gdc_jax.load_model(Path("default")).config == config
  assert gdc_jax.load_model("default").config.width == 32
