"""Any bit depth (issue 14): detection, b-bit quantization, window offsets, 16-bit in and out."""

import jax
import numpy as np
import pytest
from PIL import Image

import gdc_jax
from gdc_jax.restoration import checkpoint
from gdc_jax.apps import cli
from gdc_jax.restoration import inference
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.files import input_policy
from gdc_jax.core import metrics
from gdc_jax.core import models
from gdc_jax.core import quantize

TINY = models.ModelConfig(width=8, depth=2)


def _surface(shape=(48, 48), seed=0):
  """A smooth relief in 8-bit-scale gray levels (float, 0..255)."""
  y, x = np.mgrid[:shape[0], :shape[1]] / max(shape)
  h = 0.5 + 0.3 * np.sin(3.0 * x + seed) * np.cos(2.0 * y) + 0.15 * x
  return (255.0 * np.clip(h, 0, 1)).astype(np.float64)


def _shifted(levels, bits):
  return (np.asarray(levels, np.int64) << (16 - bits)).astype(np.uint16)


def _scaled(levels, bits):
  return np.round(np.asarray(levels) * 65535 / (2**bits - 1)).astype(np.uint16)


@pytest.mark.parametrize("bits", [2, 6, 8, 10, 12, 16])
def test_detect_bits_from_the_levels_used(bits):
  rng = np.random.default_rng(bits)
  full = rng.integers(0, 2**bits, (32, 32))
  assert input_policy.detect_bits(_shifted(full, bits)) == bits  # b bits in the high bits
  assert input_policy.detect_bits(_scaled(full, bits)) == bits  # b bits stretched to 0..65535
  # A map that uses few, consecutive levels in the middle of the range.
  few = 2**(bits - 1) + rng.integers(0, min(4, 2**(bits - 1)), (32, 32))
  few[0, :2] = 2**(bits - 1), 2**(bits - 1) + 1
  assert input_policy.detect_bits(_shifted(few, bits)) == bits
  if bits < 16:
    assert input_policy.detect_bits(_scaled(few, bits)) == bits


def test_detect_depth_gives_step_and_offset():
  depth = input_policy.detect_depth(_shifted([[3, 5], [7, 700]], 10) + 5)
  assert depth == input_policy.BitDepth(10, 16, 64.0, 5.0)
  assert input_policy.detect_depth(np.full((4, 4), 9, np.uint16)) == input_policy.BitDepth(16, 16, 1.0, 0.0)  # flat
  assert input_policy.detect_bits(np.arange(256, dtype=np.uint8).reshape(16, 16)) == 8


def test_quantize_bits_is_scale_invariant():
  h = _surface()
  np.testing.assert_array_equal(quantize.quantize_bits(h, 8), quantize.quantize(h))
  for bits in (4, 10, 12):
    g = quantize.quantize_bits(h, bits)
    truth = quantize.to_bits_scale(h, bits)
    assert g.max() <= 2**bits - 1 and np.abs(truth - g).max() <= 0.5
    np.testing.assert_allclose(quantize.from_bits_scale(truth, bits), h)


def test_window_offset_leaves_8bit_windows_alone():
  assert quantize.window_offset(np.array([[0.0, 255.0]])) == 0.0
  assert quantize.window_offset(np.array([[600.0, 700.0]])) == np.round(650.0 - 127.5)
  assert quantize.window_offset(np.array([[-7.0, 900.0]])) == np.round(446.5 - 127.5)


def _perturbed(seed=0, scale=0.1):
  """Tiny params with a non-zero output layer (init_params starts it at 0: Φ = 0)."""
  params = models.init_params(models.make_model(TINY), jax.random.key(seed), patch=8)
  rng = np.random.default_rng(seed)
  return jax.tree_util.tree_map(lambda x: x + scale * rng.standard_normal(x.shape, np.float32),
                                params)


@pytest.fixture(scope="module")
def tiny_params():
  return _perturbed()


def test_whole_level_shifts_of_deep_windows_shift_the_result(tiny_params):
  """Outside [0, 255], the network sees each window minus its whole-level offset: so adding
  256·m levels adds exactly 256·m to ĥ, for any window layout (the offsets move with it)."""
  levels = quantize.quantize_bits(_surface((40, 40)), 10)
  base = inference.tiled_restore(levels, tiny_params, TINY, bits=10, tile=24)
  shifted = inference.tiled_restore(levels + 2048.0, tiny_params, TINY, bits=12, tile=24)
  np.testing.assert_allclose(shifted - 2048.0, base, atol=1e-3)
  assert np.abs(base - levels).max() > 0.05  # the network does something
  assert np.all(np.round(base) == levels)  # the consistency clip holds at b bits


def test_restore_api_takes_bits_and_16bit_container_values(tmp_path):
  model = gdc_jax.Model(*_tiny_model(tmp_path), tmp_path)
  levels = quantize.quantize_bits(_surface((32, 32)), 10).astype(np.uint16)
  by_levels = gdc_jax.restore(levels, model=model, bits=10)
  container = gdc_jax.restore(_shifted(levels, 10), model=model)  # step 64 detected
  np.testing.assert_allclose(container / 64.0, by_levels, atol=1e-3)
  with pytest.raises(ValueError, match="outside the 6-bit range"):
    gdc_jax.restore(levels, model=model, bits=6)
  with pytest.raises(ValueError, match="does not apply"):
    gdc_jax.restore(levels.astype(np.uint8), model=model, bits=6, jpeg=True)


def _tiny_model(tmp_path):
  path = tmp_path / "tiny"
  if not path.exists():
    checkpoint.save_model(path, _perturbed(1), TINY)
  params, config, metadata = checkpoint.read_model(path)
  return params, config, metadata


def test_16bit_png_output_round_trips_at_full_precision(tmp_path):
  heights = np.random.default_rng(0).uniform(0, 255, (9, 11)).astype(np.float32)
  formats.write_height(tmp_path / "h.png", heights)
  back = formats.read_height(tmp_path / "h.png")
  assert np.abs(back - heights).max() <= 0.5 / formats.LEVELS_PER_16BIT + 1e-5
  assert pictures.read_raster(tmp_path / "h.png").dtype == np.uint16


def _restore_via_cli(tmp_path, capsys, bits):
  """b-bit levels of _surface in the high bits of a 16-bit PNG through `gdc restore`.

  Returns (levels, raw 16-bit output, stderr, truth in b-bit levels).
  """
  surface = _surface((48, 48))
  levels = quantize.quantize_bits(surface, bits)
  src = tmp_path / f"in{bits}.png"
  Image.fromarray(_shifted(levels, bits)).save(src)
  assert cli.main(["restore", str(src), "-o", str(tmp_path / "out.png"), "-q"]) == 0
  return (levels, pictures.read_raster(tmp_path / "out.png"), capsys.readouterr().err,
          quantize.to_bits_scale(surface, bits))


def test_6bit_relief_in_a_16bit_png_restores_better_than_its_input(tmp_path, capsys):
  """The shipped model through the CLI: detected 6-bit data, restored, written as 16-bit PNG."""
  levels, raw, err, truth = _restore_via_cli(tmp_path, capsys, 6)
  assert "holds 6-bit data (all values multiples of 1024)" in err
  assert raw.dtype == np.uint16
  restored = raw / 1024.0  # back in 6-bit levels; 16-bit output keeps 10 more bits
  assert np.all(np.abs(restored - levels) <= 0.5 + 1 / 1024)
  assert metrics.psnr(restored, truth, peak=63) > metrics.psnr(levels, truth, peak=63) + 1.0


def test_10bit_relief_in_a_16bit_png_restores_better_than_its_input(tmp_path, capsys):
  """10-bit data: detected, restored by the bit-depth model (--model auto), written as 16-bit PNG."""
  levels, raw, err, truth = _restore_via_cli(tmp_path, capsys, 10)
  assert "writing it through" not in err
  restored = raw / 64.0
  assert np.all(np.abs(restored - levels) <= 0.5 + 1 / 64)  # consistency, at 16-bit output precision
  assert metrics.psnr(restored, truth, peak=1023) > metrics.psnr(levels, truth, peak=1023) + 1.0


def test_12bit_data_is_written_through_at_full_precision(tmp_path, capsys):
  """Deeper than gdc_jax.MAX_MODEL_BITS: no shipped model gains there, so nothing is changed."""
  levels, raw, err, _ = _restore_via_cli(tmp_path, capsys, 12)
  assert "12-bit data" in err
  np.testing.assert_array_equal(raw / 16.0, levels)


def test_auto_picks_the_model_of_the_input():
  assert gdc_jax.auto_model(8) == "default" and gdc_jax.auto_model(6) == "bitdepth"
  assert gdc_jax.auto_model(10) == "bitdepth" and gdc_jax.auto_model(8, jpeg=True) == "jpeg"
  assert set(gdc_jax.SHIPPED_MODELS) == {"default", "jpeg", "bitdepth"}
  for name in gdc_jax.SHIPPED_MODELS:  # every shipped model is installed
    assert gdc_jax.load_model(name).config.width == 32


@pytest.mark.parametrize("argv, message", [  # --bits outside 1..16: bad usage, see the end
    (["--bits", "9"], "--bits 9 is outside 1..8, the depth of this 8-bit image"),
])
def test_bad_bits_is_one_line_and_writes_nothing(tmp_path, capsys, argv, message):
  src = tmp_path / "g.png"
  Image.fromarray(np.full((8, 8), 100, np.uint8)).save(src)
  assert cli.main(["restore", str(src), "-o", str(tmp_path / "o.png")] + argv) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and message in err[0]
  assert not (tmp_path / "o.png").exists()


def test_jpeg_with_bits_other_than_8_is_an_error(tmp_path, capsys):
  src = tmp_path / "g.jpg"
  Image.fromarray(np.full((8, 8), 100, np.uint8)).save(src, format="JPEG")
  assert cli.main(["restore", str(src), "-o", str(tmp_path / "o.png"), "--bits", "6"]) == 1
  assert "does not apply to a JPEG" in capsys.readouterr().err
  assert not (tmp_path / "o.png").exists()


# ----------------------------------------------------------------------------
# --bits names a layout, it never re-quantizes (issue 25, section 7)


def _listing(folder):
  return sorted(p.name for p in folder.iterdir())


def test_bits_below_the_levels_used_is_an_error_naming_them(tmp_path, capsys):
  src = tmp_path / "a.png"
  Image.fromarray(np.arange(256, dtype=np.uint8).reshape(16, 16)).save(src)  # 256 levels
  before = src.read_bytes()
  assert cli.main(["restore", str(src), "-o", str(tmp_path / "b.png"), "--bits", "1", "-q"]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert err == [f"gdc: error: {src}: --bits 1 holds 2 levels, but the image uses 256 distinct "
                 "levels (detected: 8-bit data); restoring it at 1 bits would merge them; give "
                 "the bits the data has"]
  assert _listing(tmp_path) == ["a.png"] and src.read_bytes() == before  # no output, no temporary


def test_8bit_levels_in_a_16bit_png_with_bits_8_are_kept(tmp_path, capsys):
  """0..255 stored as they are in 16 bits: --bits 8 reads them as levels of step 1 (not as
  multiples of 257, which flattened them), and the output is in the file's own scale."""
  levels = np.round(_surface((48, 48))).astype(np.uint16)  # whole levels 0..255, step 1
  src = tmp_path / "low.png"
  Image.fromarray(levels).save(src)
  assert pictures.read_raster(src).dtype == np.uint16
  assert cli.main(["restore", str(src), "-o", str(tmp_path / "out.png"), "--bits", "8",
                   "-q"]) == 0
  assert "multiples of 257" not in capsys.readouterr().err
  raw = pictures.read_raster(tmp_path / "out.png").astype(np.float64)
  assert np.abs(raw - levels).max() <= 0.5 + 1e-6 and np.ptp(raw) > 100  # consistent, not flat
  assert _listing(tmp_path) == ["low.png", "out.png"]


@pytest.mark.parametrize("values, bits, step", [
    (np.arange(4, dtype=np.uint8), 2, 1.0),  # 2-bit levels stored as they are in 8 bits
    (np.arange(4, dtype=np.uint8) * 64, 2, 64.0),  # in the high bits
    (np.arange(4, dtype=np.uint8) * 85, 2, 85.0),  # stretched to 0..255
])
def test_depth_for_bits_keeps_every_level(values, bits, step):
  depth = input_policy.depth_for_bits(values, bits, 8)
  assert depth.bits == bits and depth.step == step
  (g,) = [input_policy.interpret_image("x.png", np.tile(values, (4, 1)), bits=bits)]
  assert np.unique(g.levels).size == 4


def test_bits_that_would_merge_values_is_an_error():
  values = np.array([0, 1000, 1001, 40000], np.uint16)  # 4 values, no 2-bit layout
  with pytest.raises(input_policy.InputError, match=r"x.png: the image's 4 distinct values are "
                                                    r"not 2-bit levels .* bits=2 would merge some"):
    input_policy.depth_for_bits(values, 2, 16, "x.png")
  with pytest.raises(input_policy.InputError, match=r"bits=4: the image's whole numbers 0..40 are "
                                                    "outside the 4-bit range 0..15"):
    input_policy.interpret_image("f.tif", np.linspace(0, 40, 16).round().reshape(4, 4), bits=4)


@pytest.mark.parametrize("value", ["0", "17", "1.5", "x"])
def test_bits_outside_1_to_16_is_bad_usage(tmp_path, capsys, value):
  src = tmp_path / "g.png"
  Image.fromarray(np.full((8, 8), 100, np.uint8)).save(src)
  with pytest.raises(SystemExit) as info:
    cli.main(["restore", str(src), "-o", str(tmp_path / "o.png"), "--bits", value])
  assert info.value.code == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert err[-1].startswith("gdc restore: error: argument --bits: ") and value in err[-1]
  assert _listing(tmp_path) == ["g.png"]
