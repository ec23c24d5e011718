"""Tiled inference: agreement with the whole image, consistency, compiling once, ensemble."""

import dataclasses
import functools

import jax
import ml_collections
import numpy as np
import pytest
from hypothesis import given, settings
import hypothesis.strategies as st

from gdc_jax.restoration import inference
from gdc_jax.core import models

TINY = models.ModelConfig(width=8, depth=2)
# Radius 3 + 2·(1 + 3) = 11 px: tiles of 32 keep 10 px per window.
DILATED = models.ModelConfig(width=8, depth=2, architecture="dilated", dilations=(1, 3))


@functools.partial(jax.jit, static_argnums=(0, 1, 2))  # one compile instead of op-by-op init
def _perturbed_params(config, seed=0, scale=0.3):
  """Random params (the zero-initialised output conv would make Φ = 0 everywhere)."""
  params = models.init_params(models.make_model(config), jax.random.key(seed), patch=8)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
  leaves = [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
  return jax.tree_util.tree_unflatten(tree, leaves)


def _relief(shape, seed=0):
  """8-bit relief with slopes and flats, uint8 [H, W]."""
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[:shape[0], :shape[1]]
  h = 128 + 0.4 * x - 0.3 * y + 20 * np.sin(x / 7.0) * np.cos(y / 5.0)
  h = h + rng.normal(0, 2, shape)
  return np.clip(np.round(h), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def tiny_params():
  return _perturbed_params(TINY)


@pytest.mark.parametrize("config", [TINY, DILATED], ids=["gdcnet", "dilated"])
@pytest.mark.parametrize("shape,tile", [((61, 83), 32), ((61, 83), 33), ((40, 200), 64),
                                        ((31, 31), 64), ((5, 70), 24), ((2, 2), 32)])
def test_tiled_agrees_with_whole_image(config, shape, tile):
  params = _perturbed_params(config)
  gray = _relief(shape)
  whole = inference.restore_whole(gray, params, config)
  tiled = inference.tiled_restore(gray, params, config, tile=tile, batch_size=3)
  assert tiled.shape == gray.shape and tiled.dtype == np.float32
  assert np.abs(whole - gray).max() > 0.1  # the residual is not trivially zero
  np.testing.assert_allclose(tiled, whole, rtol=0, atol=1e-5)


def test_batch_of_images_agrees_with_single_images(tiny_params):
  gray = np.stack([_relief((45, 50), seed=s) for s in range(3)])
  batch = inference.tiled_restore(gray, tiny_params, TINY, tile=32, batch_size=4)
  assert batch.shape == gray.shape
  for k in range(3):
    np.testing.assert_allclose(batch[k], inference.restore_whole(gray[k], tiny_params, TINY),
                               rtol=0, atol=1e-5)


def test_padding_only_the_input_would_not_reproduce_the_borders(tiny_params):
  """Why windows are never padded: hidden layers outside the image hold relu(bias), not 0."""
  gray = _relief((24, 24)).astype(np.float32)
  whole = inference.restore_whole(gray, tiny_params, TINY)
  padded = np.pad(gray, 8, constant_values=TINY.input_offset)
  naive = inference.restore_whole(padded, tiny_params, TINY)[8:-8, 8:-8]
  assert np.abs(naive - whole).max() > 1e-3


def test_uint8_and_float_inputs_agree_and_config_dict_is_accepted(tiny_params):
  gray = _relief((20, 30))
  config = ml_collections.ConfigDict(dict(TINY.to_dict(), patch_size=64))
  a = inference.tiled_restore(gray, tiny_params, TINY, tile=32)
  b = inference.tiled_restore(gray.astype(np.float32), tiny_params, config, tile=32)
  np.testing.assert_array_equal(a, b)


def test_bounded_output_requantizes_to_the_input_even_when_saturated():
  """0.5·tanh saturates to exactly ±0.5 in float32; the clip keeps round(ĥ) == h_g."""
  params = jax.tree_util.tree_map(lambda x: x, _perturbed_params(TINY))
  params["output"]["kernel"] = params["output"]["kernel"] * 1e4
  gray = np.tile(np.arange(256, dtype=np.uint8), (6, 1))  # every level, odd and even
  raw = jax.jit(models.make_model(TINY).apply)({"params": params}, gray[None, ..., None] * 1.0)
  assert np.abs(np.asarray(raw)).max() == 0.5  # the tie is real without the clip
  restored = inference.tiled_restore(gray, params, TINY, tile=32)
  np.testing.assert_array_equal(np.round(restored), gray)
  assert np.abs(restored - gray).max() <= inference.RESIDUAL_CLIP + 1e-4  # + float32 rounding of g + Φ


@settings(max_examples=20, deadline=None)
@given(st.integers(2, 300), st.integers(40, 120), st.integers(0, 15))
def test_windows_cover_the_axis_once_and_keep_the_halo(length, tile, halo_px):
  windows = inference.windows_1d(length, tile, halo_px)
  size = min(tile, length)
  assert windows[0].keep_lo == 0 and windows[-1].keep_hi == length
  for a, b in zip(windows, windows[1:]):
    assert a.keep_hi == b.keep_lo
  for w in windows:
    assert 0 <= w.start and w.start + size <= length
    assert w.keep_lo < w.keep_hi
    if w.start > 0:
      assert w.keep_lo - w.start >= halo_px
    if w.start + size < length:
      assert w.start + size - w.keep_hi >= halo_px


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 3000), st.integers(40, 600), st.integers(0, 19))
def test_window_size_shrinks_without_adding_windows(length, tile, halo_px):
  size = inference.window_size(length, tile, halo_px)
  assert size <= min(tile, length)
  if length > tile:
    assert size > 2 * halo_px
    assert (len(inference.windows_1d(length, size, halo_px))
            <= len(inference.windows_1d(length, tile, halo_px)))


@pytest.mark.parametrize("shape,tile,batch_size,windows,batch", [
    ((31, 31), 64, 2, 1, 1),   # one window runs alone, not beside a padded copy
    ((70, 90), 20, 3, 48, 3),  # 48 windows: 16 calls of 3
    ((70, 45), 24, 3, 15, 3),  # 15 windows: 5 calls of 3
    ((60, 60), 40, 3, 4, 2),   # 4 windows: 2 calls of 2 rather than 2 calls of 3
])
def test_plan_shrinks_the_batch_to_the_fewest_windows_per_call(shape, tile, batch_size,
                                                               windows, batch):
  plan = inference.plan_windows(*shape, models.ModelConfig(depth=1), tile=tile,
                                batch_size=batch_size)
  assert plan.windows == windows and plan.batch_size == batch
  calls = -(-windows // batch_size)
  assert -(-windows // plan.batch_size) == calls


def test_many_tiles_compile_once():
  config = models.ModelConfig(width=4, depth=1, input_offset=100.0)  # a fresh jit cache entry
  params = _perturbed_params(config)
  gray = _relief((70, 90))
  inference.tiled_restore(gray, params, config, tile=40, batch_size=3)  # 4 x 5 windows, last batch padded
  inference.tiled_restore(_relief((70, 90), seed=1), params, config, tile=40, batch_size=3)
  assert inference._jitted_apply(config)._cache_size() == 1  # pylint: disable=protected-access


def test_mask_keeps_the_8bit_value_outside(tiny_params):
  gray = _relief((30, 30))
  mask = np.zeros(gray.shape, bool)
  mask[5:20, 8:25] = True
  restored = inference.tiled_restore(gray, tiny_params, TINY, tile=32, mask=mask)
  np.testing.assert_array_equal(restored[~mask], gray[~mask])
  assert np.abs(restored[mask] - gray[mask]).max() > 0.1


@pytest.mark.parametrize("shape", [(1, 40), (40, 1), (0, 5)])
def test_images_below_the_minimum_side_are_refused(tiny_params, shape):
  with pytest.raises(ValueError, match="minimum 2x2"):
    inference.tiled_restore(np.zeros(shape, np.uint8), tiny_params, TINY)


def test_tile_must_exceed_the_halo(tiny_params):
  with pytest.raises(ValueError, match="halo"):
    inference.tiled_restore(_relief((100, 100)), tiny_params, TINY, tile=2 * inference.halo(TINY))


def test_halo_is_the_dependency_radius():
  for depth in (1, 2, 16):
    config = models.ModelConfig(depth=depth)
    assert inference.halo(config) == models.receptive_field(config) // 2 == 2 * depth + 3
  assert inference.halo(DILATED) == models.receptive_field(DILATED) // 2 == 3 + 2 * (1 + 3)


@pytest.mark.parametrize("config", [TINY, DILATED], ids=["gdcnet", "dilated"])
def test_a_halo_one_pixel_short_of_the_radius_breaks_the_agreement(config, monkeypatch):
  params = _perturbed_params(config)
  gray = _relief((61, 83))
  whole = inference.restore_whole(gray, params, config)
  np.testing.assert_allclose(inference.tiled_restore(gray, params, config, tile=32, batch_size=3), whole,
                             rtol=0, atol=1e-5)
  monkeypatch.setattr(inference, "HALO_MARGIN", inference.HALO_MARGIN - 1)
  tiled = inference.tiled_restore(gray, params, config, tile=32, batch_size=3)
  assert np.abs(tiled - whole).max() > 1e-3


def test_the_dihedral_transforms_are_the_8_symmetries_and_invert():
  image = np.arange(12.0).reshape(1, 3, 4)
  moved = [inference.dihedral(image, k) for k in inference.DIHEDRAL]
  assert len({m.tobytes() + bytes(m.shape) for m in moved}) == 8
  for k, m in zip(inference.DIHEDRAL, moved):
    np.testing.assert_array_equal(inference.dihedral_inverse(m, k), image)


def test_ensemble_averages_the_8_transformed_restores(tiny_params):
  """Φ̄ = clip(1/8 Σ_g g⁻¹ Φ(g h_g)): the mean of the raw residuals, clipped once."""
  gray = _relief((30, 41)).astype(np.float32)
  phi = lambda x: np.asarray(models.make_model(TINY).apply({"params": tiny_params},
                                                           x[None, ..., None]))[0, ..., 0]
  want = np.mean([inference.dihedral_inverse(phi(inference.dihedral(gray, k)), k)
                  for k in inference.DIHEDRAL], axis=0)
  want = np.clip(want, -inference.RESIDUAL_CLIP, inference.RESIDUAL_CLIP)
  got = inference.tiled_restore(gray, tiny_params, TINY, tile=32, ensemble=True) - gray
  np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
  # The ensemble is itself equivariant: restoring a rotated mirror rotates the restore.
  for k in (1, 6):
    np.testing.assert_allclose(
        inference.tiled_restore(inference.dihedral(gray, k), tiny_params, TINY, tile=32, ensemble=True),
        inference.dihedral(got + gray, k), rtol=0, atol=1e-5)


@pytest.mark.parametrize("config", [TINY, DILATED], ids=["gdcnet", "dilated"])
def test_ensemble_requantizes_to_the_input(config):
  params = _perturbed_params(config, seed=3)
  params["output"]["kernel"] = params["output"]["kernel"] * 1e3  # saturated residuals
  rng = np.random.default_rng(0)
  for shape in [(6, 256), (33, 20)]:
    gray = rng.integers(0, 256, shape).astype(np.uint8)
    gray[0, :min(256, shape[1])] = np.arange(min(256, shape[1]))
    mask = rng.random(shape) < 0.8
    restored = inference.tiled_restore(gray, params, config, tile=32, ensemble=True, mask=mask)
    np.testing.assert_array_equal(np.round(restored), gray)
    np.testing.assert_array_equal(restored[~mask], gray[~mask])
    assert np.abs(restored - gray).max() <= inference.RESIDUAL_CLIP + 1e-4


def test_restore_with_another_apply_fn_uses_the_same_windows_and_clip(tiny_params):
  calls = []
  model = models.make_model(TINY)

  def apply_fn(params, windows):
    calls.append(windows.shape)
    return 1e3 * np.asarray(model.apply({"params": params}, windows))  # saturates: clip applies

  gray = _relief((61, 83))
  plan = inference.plan_windows(61, 83, TINY, tile=32, batch_size=3)
  restored = inference.tiled_restore(gray, tiny_params, TINY, tile=32, batch_size=3, apply_fn=apply_fn)
  assert calls == [(plan.batch_size, plan.win_h, plan.win_w, 1)] * -(-plan.windows // 3)
  np.testing.assert_array_equal(np.round(restored), gray)
  assert np.abs(restored - gray).max() == pytest.approx(inference.RESIDUAL_CLIP, abs=1e-4)


# ----------------------------------------------------------------------------
# UNet: a stride-4 tiny one (radius 28) and a stride-8 one (radius 60, halo 64)

UNET = models.ModelConfig(architecture="unet", width=4, widths=(4, 4, 4), depth=1)
UNET8 = models.ModelConfig(architecture="unet", width=3, widths=(3, 4, 5, 6), depth=1)
UNET_DEEP = models.ModelConfig(architecture="unet", width=3, widths=(3, 4, 5), depth=1,
                               decoder_depths=(2, 1))  # more decoder blocks: a wider halo


def _numpy_perturbed(config, scale=0.05):
  rng = np.random.default_rng(0)
  params = models.init_params(models.make_model(config), jax.random.key(0), patch=8)
  return jax.tree_util.tree_map(
      lambda x: np.asarray(x) + np.float32(scale) * rng.standard_normal(x.shape, np.float32), params)


@pytest.mark.parametrize("config", [UNET, UNET8, UNET_DEEP], ids=["stride4", "stride8", "deep"])
@pytest.mark.parametrize("shape,extra", [((61, 83), 8), ((40, 200), 16), ((150, 150), 8),
                                         ((5, 70), 4), ((2, 2), 0), ((31, 31), 0)])
def test_unet_tiled_agrees_with_whole_image(config, shape, extra):
  """Sides no multiple of the stride, several windows per axis: the whole-image network exactly."""
  params = _numpy_perturbed(config)
  gray = _relief(shape)
  tile = max(64, 2 * inference.halo(config) + extra)
  whole = inference.restore_whole(gray, params, config)
  tiled = inference.tiled_restore(gray, params, config, tile=tile, batch_size=3)
  assert tiled.shape == gray.shape
  residual = whole - gray
  assert np.abs(residual).max() > 0.02 and (np.abs(residual) < inference.RESIDUAL_CLIP).mean() > 0.5
  np.testing.assert_allclose(tiled, whole, rtol=0, atol=2e-5)


def test_unet_windows_start_on_its_grid():
  padded = inference.pad_to_stride(np.zeros((1, 150, 150), np.float32), UNET.stride)
  assert padded.shape == (1, 152, 152)
  plan = inference.plan_windows(152, 152, UNET, tile=2 * inference.halo(UNET) + 8)
  assert plan.windows > 4 and plan.win_h % UNET.stride == 0
  assert all(w.start % UNET.stride == 0 for w in plan.rows + plan.cols)
  with pytest.raises(ValueError, match="stride"):
    inference.plan_windows(150, 152, UNET)


def test_unet_halo_one_stride_short_breaks_the_agreement(monkeypatch):
  config = dataclasses.replace(UNET, bounded=False)  # no clip to hide a difference
  params = _numpy_perturbed(config, scale=0.3)  # the reach of the deepest taps shows
  gray = _relief((150, 150))
  whole = inference.restore_whole(gray, params, config)
  assert inference.halo(config) == config.radius == 28
  np.testing.assert_allclose(inference.tiled_restore(gray, params, config, tile=64), whole,
                             rtol=0, atol=1e-4)
  monkeypatch.setattr(inference, "HALO_MARGIN", -config.stride)
  tiled = inference.tiled_restore(gray, params, config, tile=64, batch_size=3)
  assert np.abs(tiled - whole).max() > 1e-3


def test_unet_ensemble_requantizes_to_a_non_square_input():
  params = _numpy_perturbed(UNET, scale=0.2)
  gray = _relief((37, 50))
  restored = inference.tiled_restore(gray, params, UNET, tile=64, ensemble=True)
  assert np.array_equal(np.round(restored), gray) and np.abs(restored - gray).max() > 0.05


def test_a_wide_halo_widens_the_default_tile():
  candidate = models.ModelConfig(architecture="unet", width=16, widths=(16, 32, 48, 64, 96, 128),
                                 depth=1)
  assert inference.halo(candidate) == 256
  assert inference.default_tile(8, candidate) == inference.WIDE_TILE_HALOS * 256 == 2048
  assert inference.default_tile(8, UNET) == inference.DEFAULT_TILE
  assert inference.default_tile(8, TINY) == inference.DEFAULT_TILE
  assert inference.default_tile(10, TINY) == inference.DEEP_TILE
