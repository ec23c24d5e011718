"""JPEG inputs (issue 14): the degradation, the frame header, training patches, the JPEG model."""

import dataclasses

import numpy as np
import pytest
from PIL import Image

import gdc_jax
from gdc_jax.files import input_policy
from gdc_jax.restoration import pipeline
from gdc_jax.restoration import registry
from gdc_jax.apps import cli
from gdc_jax.files import datasets
from gdc_jax.training import data
from gdc_jax.restoration import inference
from gdc_jax.core import jpeg
from gdc_jax.core import metrics
from gdc_jax.core import quantize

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
  source = data.ImageSource(datasets.load_manifest(root).split("train"))
  plain = data.PatchOptions(patch=16, mask_fraction=0.9, patches_per_image=1, augment_flips=True,
                            augment_rotations=True, height_scale_min=0.5, height_scale_max=1.0,
                            height_offset_max=0.5)
  jpegd = dataclasses.replace(plain, jpeg_quality_min=70, jpeg_quality_max=70)
  a, b = data.make_patch(source, plain, 0, 3), data.make_patch(source, jpegd, 0, 3)
  np.testing.assert_array_equal(a["truth"], b["truth"])  # the same patch, only degraded
  np.testing.assert_array_equal(b["gray"][..., 0],
                                jpeg.jpeg_roundtrip(a["gray"][..., 0].astype(np.uint8), 70))


def test_auto_model_is_jpeg_for_jpeg_inputs():
  assert registry.auto_model(8, jpeg=True) == "jpeg"
  assert registry.auto_model(8) == "default" and registry.auto_model(4) == "bitdepth"


def test_jpeg_model_beats_the_decoded_jpeg_on_a_fresh_relief():
  truth = _relief((64, 64), seed=1)
  for quality in (75, 90):
    decoded = jpeg.degrade(truth, quality)
    restored = gdc_jax.restore(decoded.astype(np.uint8), jpeg=True)
    model = gdc_jax.load_model("jpeg")
    assert np.abs(restored - decoded).max() <= inference.residual_clip(model.config)
    assert metrics.psnr(restored, truth) > metrics.psnr(decoded, truth) + 1.0


def test_the_table_read_from_a_file_is_the_one_pillow_writes_at_that_quality(tmp_path):
  gray = quantize.to_uint(_relief((40, 56)))
  for quality in (60, 95):
    Image.fromarray(gray, mode="L").save(tmp_path / f"q{quality}.jpg", quality=quality)
    table = jpeg.read_luma_table(tmp_path / f"q{quality}.jpg")
    np.testing.assert_array_equal(table, jpeg.quantization_table(quality))
  assert table.shape == (8, 8) and table[0, 0] == 2.0  # q95: the DC step is 2
  Image.fromarray(gray, mode="L").save(tmp_path / "relief.png")
  assert jpeg.read_luma_table(tmp_path / "relief.png") is None


def test_projection_keeps_the_file_and_moves_towards_every_map_that_encodes_to_it():
  """P onto the coefficient cells: idempotent, same coefficients, closer to the encoded map."""
  truth = _relief((44, 60), seed=2)  # sides not multiples of 8: edge-padded blocks
  encoded = quantize.quantize(truth)
  table = jpeg.quantization_table(95)  # fine steps: the noise below leaves most cells
  decoded = jpeg.degrade(truth, 95)
  rng = np.random.default_rng(0)
  guess = encoded + rng.normal(0, 3, encoded.shape)  # some estimate of the map
  projected = jpeg.project_coefficients(guess, decoded, table)
  assert projected.shape == truth.shape and projected.dtype == np.float32
  np.testing.assert_allclose(jpeg.project_coefficients(projected, decoded, table), projected,
                             atol=1e-3)
  np.testing.assert_array_equal(projected[40:, :], np.float32(guess[40:, :]))  # cut blocks: kept
  whole = (slice(0, 40), slice(0, 56))
  assert (np.linalg.norm((projected - encoded)[whole])
          < 0.8 * np.linalg.norm((guess - encoded)[whole]))
  np.testing.assert_allclose(jpeg.project_coefficients(decoded, decoded, table), decoded,
                             atol=1e-6)

  with pytest.raises(ValueError, match="quantization table"):
    jpeg.project_coefficients(guess, decoded, np.zeros((8, 8)))
  with pytest.raises(ValueError, match="must be one"):
    jpeg.project_coefficients(guess[:-1], decoded, table)


def test_restore_projects_onto_the_jpeg_table():
  truth = _relief((64, 64), seed=3)
  decoded = jpeg.degrade(truth, 95).astype(np.uint8)
  table = jpeg.quantization_table(95)
  plain = gdc_jax.restore(decoded, jpeg=True)
  projected = gdc_jax.restore(decoded, jpeg=True, jpeg_table=table)
  np.testing.assert_allclose(jpeg.project_coefficients(projected, decoded, table), projected,
                             atol=1e-3)
  assert metrics.psnr(projected, truth) > metrics.psnr(decoded, truth) + 1.0
  assert not np.allclose(projected, plain, atol=1e-3)
  with pytest.raises(ValueError, match="pass jpeg=True"):
    gdc_jax.restore(decoded, jpeg_table=table)
  with pytest.raises(ValueError, match="a JPEG is 8-bit"):
    pipeline.restore(input_policy.GrayInput(decoded, None, False, 10, True, jpeg_table=table),
                     model="jpeg")


def test_gdc_restore_of_a_jpeg_file_uses_its_table(tmp_path):
  truth = _relief((64, 64), seed=4)
  Image.fromarray(quantize.to_uint(truth), mode="L").save(tmp_path / "in.jpg", quality=95)
  assert cli.main(["restore", str(tmp_path / "in.jpg"), "-o", str(tmp_path / "out.npy"),
                   "-q", "--units", "levels"]) == 0
  out = np.load(tmp_path / "out.npy")
  decoded = np.asarray(Image.open(tmp_path / "in.jpg").convert("L"), np.float64)
  np.testing.assert_allclose(jpeg.project_coefficients(out, decoded, jpeg.quantization_table(95)),
                             out, atol=2e-3)


def test_jpeg_patches_carry_their_table_and_the_train_step_scores_the_projection(tmp_path):
  import functools  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  from gdc_jax.training import train  # pylint: disable=g-import-not-at-top

  root = tiny_dataset.make_dataset(tmp_path / "ds", resolution=32, splits=("train", "val"))
  source = data.ImageSource(datasets.load_manifest(root).split("train"))
  options = data.PatchOptions(patch=16, mask_fraction=0.9, patches_per_image=1,
                              augment_flips=False, augment_rotations=False,
                              height_scale_min=1.0, height_scale_max=1.0, height_offset_max=0.0,
                              jpeg_quality_min=90, jpeg_quality_max=90, jpeg_projection=True)
  patches = [data.make_patch(source, options, 0, i) for i in range(2)]
  np.testing.assert_array_equal(patches[0]["jpeg_table"], jpeg.quantization_table(90))
  batch = {k: jnp.stack([p[k] for p in patches]) for k in patches[0]}
  # The JAX projection is the NumPy one, batched.
  estimate = batch["gray"] + 0.7 * jnp.sin(batch["truth"])
  projected = jpeg.project_coefficients_jax(estimate, batch["gray"], batch["jpeg_table"])
  for i in range(2):
    np.testing.assert_allclose(
        np.asarray(projected[i, ..., 0]),
        jpeg.project_coefficients(estimate[i, ..., 0], batch["gray"][i, ..., 0],
                                  jpeg.quantization_table(90)), atol=1e-3)
  # The step's loss is that of the projected restoration, not of the raw one.
  config = tiny_dataset.micro_config("", residual_bound=8.0)
  model = models.make_model(config)
  optimizer = train.make_optimizer(config)
  loss_fn = train.make_loss_fn(config.loss)
  fresh = train.init_train_state(config, model, optimizer, train.make_mesh())
  leaves, tree = jax.tree.flatten(fresh.params)  # away from Φ = 0, which projects onto itself
  keys = jax.random.split(jax.random.key(1), len(leaves))
  state = fresh.replace(params=jax.tree.unflatten(tree, [
      x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]))
  step = jax.jit(functools.partial(train.train_step, model=model, optimizer=optimizer,
                                   loss_fn=loss_fn, saturation_threshold=7.9))
  plain = {k: v for k, v in batch.items() if k != "jpeg_table"}
  residual = model.apply({"params": state.params}, batch["gray"])
  scored = jpeg.project_coefficients_jax(batch["gray"] + residual, batch["gray"],
                                         batch["jpeg_table"]) - batch["gray"]
  want = loss_fn(scored, batch["gray"], batch["truth"], batch["mask"])
  _, with_table = step(state, batch)
  np.testing.assert_allclose(float(with_table["loss"]), float(want), rtol=1e-5)
  _, without = step(state, plain)
  assert float(without["loss"]) != pytest.approx(float(with_table["loss"]), rel=1e-4)
