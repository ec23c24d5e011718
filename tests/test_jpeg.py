"""JPEG inputs (issue 14): the degradation, the frame header, training patches, the JPEG model."""

import dataclasses

import numpy as np
import pytest
from PIL import Image

import gdc_jax
from gdc_jax import cli
from gdc_jax import data
from gdc_jax import inference
from gdc_jax import jpeg
from gdc_jax import metrics
from gdc_jax import quantize

import tiny_dataset


def _relief(shape=(64, 64), seed=0):
  """A fresh smooth relief in gray levels (float), not from any dataset."""
  y, x = np.mgrid[:shape[0], :shape[1]] / max(shape)
  h = 120 + 70 * np.exp(-((x - 0.5) ** 2 + (y - 0.45) ** 2) / 0.06) + 20 * np.sin(5 * x + seed) * y
  return np.clip(h, 0, 255)


def test_jpeg_roundtrip_is_lossy_less_so_at_high_quality():
  gray = quantize.to_uint(_relief())
  errors = [np.abs(jpeg.jpeg_roundtrip(gray, q).astype(float) - gray).mean() for q in (60, 95)]
  assert jpeg.jpeg_roundtrip(gray, 90).dtype == np.uint8
  assert errors[0] > errors[1] > 0
  with pytest.raises(ValueError, match="quality"):
    jpeg.jpeg_roundtrip(gray, 0)


def test_frame_header_reads_precision_and_components(tmp_path):
  Image.fromarray(np.zeros((8, 8), np.uint8)).save(tmp_path / "g.jpg", format="JPEG")
  Image.new("CMYK", (8, 8)).save(tmp_path / "c.jpg", format="JPEG")
  assert jpeg.frame_header((tmp_path / "g.jpg").read_bytes()) == (8, 1)
  assert jpeg.frame_header((tmp_path / "c.jpg").read_bytes()) == (8, 4)
  assert jpeg.frame_header(b"\x89PNG\r\n") is None


def test_patches_are_jpeg_of_the_quantized_patch(tmp_path):
  root = tiny_dataset.make_dataset(tmp_path / "ds", resolution=32, splits=("train", "val"))
  source = data.ImageSource(data.load_manifest(root).split("train"))
  plain = data.PatchOptions(patch=16, mask_fraction=0.9, patches_per_image=1, augment_flips=True,
                            augment_rotations=True, height_scale_min=0.5, height_scale_max=1.0,
                            height_offset_max=0.5)
  jpegd = dataclasses.replace(plain, jpeg_quality_min=70, jpeg_quality_max=70)
  a, b = data.make_patch(source, plain, 0, 3), data.make_patch(source, jpegd, 0, 3)
  np.testing.assert_array_equal(a["truth"], b["truth"])  # the same patch, only degraded
  np.testing.assert_array_equal(b["gray"][..., 0],
                                jpeg.jpeg_roundtrip(a["gray"][..., 0].astype(np.uint8), 70))


def test_auto_model_is_jpeg_for_jpeg_inputs():
  assert cli.model_name("default", True) == "default"
  assert cli.model_name("auto", False) == cli.DEFAULT_MODEL
  want = "jpeg" if "jpeg" in gdc_jax.SHIPPED_MODELS else "default"
  assert cli.model_name("auto", True) == want


def test_jpeg_model_beats_the_decoded_jpeg_on_a_fresh_relief():
  truth = _relief((64, 64), seed=1)
  for quality in (75, 90):
    decoded = jpeg.degrade(truth, quality)
    restored = gdc_jax.restore(decoded.astype(np.uint8), jpeg=True)
    model = gdc_jax.load_model("jpeg")
    assert np.abs(restored - decoded).max() <= inference.residual_clip(model.config)
    assert metrics.psnr(restored, truth) > metrics.psnr(decoded, truth) + 1.0
