"""GDCNet and DilatedNet: bounded output, parameter count, receptive field, ModelConfig."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
import hypothesis.strategies as st

from gdc_jax.core import models
from gdc_jax.restoration import registry
from gdc_jax.restoration import model_folder


def _perturbed_params(model, seed=0, scale=1.0, patch=16):
  params = models.init_params(model, jax.random.key(seed), patch=patch)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
  leaves = [x + scale * 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
  return jax.tree_util.tree_unflatten(tree, leaves)


def test_default_parameter_count_is_stated():
  model = models.GDCNet()
  shapes = jax.eval_shape(lambda: models.init_params(model, jax.random.key(0), patch=8))
  assert models.count_params(shapes) == 1_219_841


def test_zero_initialised_output_returns_the_input():
  model = models.GDCNet(width=8, depth=2)
  params = models.init_params(model, jax.random.key(0))
  out = model.apply({"params": params}, jnp.full((1, 8, 8, 1), 77.0))
  assert out.shape == (1, 8, 8, 1)
  np.testing.assert_array_equal(np.asarray(out), 0.0)


@settings(max_examples=10, deadline=None)
@given(st.sampled_from([0.0, 255.0, 1e4, -1e4]), st.integers(0, 3))
def test_bounded_residual_stays_in_half_cell_for_extreme_inputs(level, seed):
  model = models.GDCNet(width=8, depth=2)
  params = _perturbed_params(model, seed, scale=10.0)
  rng = np.random.default_rng(seed)
  gray = np.where(rng.random((2, 12, 12, 1)) < 0.5, level, 255.0 - level).astype(np.float32)
  out = np.asarray(model.apply({"params": params}, gray))
  assert np.all(np.isfinite(out))
  assert np.all(np.abs(out) <= models.RESIDUAL_BOUND)


def test_unbounded_model_can_leave_the_cell():
  model = models.GDCNet(width=8, depth=2, bounded=False)
  params = _perturbed_params(model, scale=10.0)
  gray = np.random.default_rng(0).uniform(0, 255, (1, 12, 12, 1)).astype(np.float32)
  out = np.asarray(model.apply({"params": params}, gray))
  assert np.abs(out).max() > 0.5


@pytest.mark.parametrize("config", [
    models.ModelConfig(width=4, depth=1), models.ModelConfig(width=4, depth=3),
    models.ModelConfig(width=4, depth=2, architecture="dilated", dilations=(1, 3)),
    models.ModelConfig(width=4, depth=3, architecture="dilated", dilations=(2, 1))])
def test_receptive_field_measured_from_gradient_support(config):
  model = models.make_model(dataclasses.replace(config, bounded=False))
  size = models.receptive_field(config) + 10
  params = _perturbed_params(model, patch=size)
  centre = size // 2

  def centre_output(gray):
    return model.apply({"params": params}, gray)[0, centre, centre, 0]

  gray = np.random.default_rng(1).uniform(0, 255, (1, size, size, 1)).astype(np.float32)
  grad = np.asarray(jax.grad(centre_output)(jnp.asarray(gray)))[0, ..., 0]
  rows, cols = np.nonzero(np.abs(grad) > 0)
  side = rows.max() - rows.min() + 1
  assert side == cols.max() - cols.min() + 1 == models.receptive_field(config)
  assert side == 2 * (3 + 2 * sum(models.block_dilations(config.depth, config.dilations))) + 1


def test_gdcnet_receptive_field_is_4d_plus_7():
  for depth in (1, 8, 16):
    assert models.receptive_field(models.ModelConfig(depth=depth)) == 4 * depth + 7


def test_dilated_w32_d8_reaches_127_px_at_gdcnet_cost():
  gdcnet = models.ModelConfig(width=32, depth=8)
  dilated = models.ModelConfig(width=32, depth=8, architecture="dilated", dilations=(1, 2, 4, 8))
  assert models.block_dilations(8, (1, 2, 4, 8)) == (1, 2, 4, 8, 1, 2, 4, 8)
  assert (models.receptive_field(gdcnet), models.receptive_field(dilated)) == (39, 127)
  shapes = [jax.eval_shape(lambda c=c: models.init_params(models.make_model(c), jax.random.key(0),
                                                          patch=8)) for c in (gdcnet, dilated)]
  assert jax.tree_util.tree_map(lambda x: x.shape, shapes[0]) == jax.tree_util.tree_map(
      lambda x: x.shape, shapes[1])  # same parameters, same FLOPs per pixel
  assert isinstance(models.make_model(dilated), models.DilatedNet)
  assert type(models.make_model(gdcnet)) is models.GDCNet  # pylint: disable=unidiomatic-typecheck


def test_dilated_net_is_a_zero_initialised_bounded_residual():
  model = models.make_model(models.ModelConfig(width=4, depth=2, architecture="dilated",
                                               dilations=(1, 4)))
  assert np.all(np.asarray(model.apply({"params": models.init_params(model, jax.random.key(0))},
                                       jnp.full((1, 8, 8, 1), 77.0))) == 0.0)
  params = _perturbed_params(model, scale=10.0)
  gray = np.random.default_rng(0).choice([0.0, 255.0], (1, 12, 12, 1)).astype(np.float32)
  out = np.asarray(model.apply({"params": params}, gray))
  assert np.all(np.abs(out) <= models.RESIDUAL_BOUND) and np.abs(out).max() > 0.1


def test_rejects_wrong_input_shape():
  model = models.GDCNet(width=4, depth=1)
  with pytest.raises(ValueError, match=r"\[B, H, W, 1\]"):
    model.init(jax.random.key(0), jnp.zeros((8, 8)))


def _fields(**overrides):
  fields = dict(width=16, depth=3, bounded=False, input_offset=127.5, input_scale=1 / 32,
                architecture="gdcnet", dilations=(1, 2))
  return dict(fields, **overrides)


def test_model_config_reads_every_field_from_a_mapping():
  cfg = models.ModelConfig.from_config(dict(_fields(), lr=1e-3))
  assert cfg == models.ModelConfig(width=16, depth=3, bounded=False)
  assert cfg.dilations == ()  # GDCNet's blocks are undilated: equal configs, equal networks
  assert models.make_model(cfg).width == 16
  dilated = models.ModelConfig.from_config(_fields(architecture="dilated"))
  assert dilated.dilations == (1, 2) and models.make_model(dilated).dilations == (1, 2)


def test_model_config_from_a_config_without_a_field_fails_naming_it():
  fields = _fields()
  del fields["architecture"]
  with pytest.raises(ValueError, match="architecture"):
    models.ModelConfig.from_config(fields)


def test_model_config_reads_the_default_config():
  from experiments.configs import default
  config = default.get_config()
  cfg = models.ModelConfig.from_config(config)
  assert cfg.architecture == config.architecture == "gdcnet"
  config.architecture = "dilated"
  assert models.ModelConfig.from_config(config).dilations == tuple(config.dilations)


@pytest.mark.parametrize("fields,match", [(dict(architecture="resnet"), "architecture 'resnet'"),
                                          (dict(architecture="unet"), "architecture 'unet'"),
                                          (dict(architecture="unet", width=4, widths=(4,)),
                                           "at least two"),
                                          (dict(architecture="unet", width=8, widths=(4, 8)),
                                           "width 8 must equal"),
                                          (dict(architecture="dilated", dilations=()), "dilations"),
                                          (dict(architecture="dilated", dilations=(1, 0)),
                                           "dilations"),
                                          (dict(depth=0), "depth 0")])
def test_model_config_rejects_bad_fields(fields, match):
  with pytest.raises(ValueError, match=match):
    models.ModelConfig(**fields)


def test_model_config_json_round_trip_keeps_equality():
  cfg = models.ModelConfig(width=8, depth=2, architecture="dilated", dilations=(1, 2, 4))
  record = json.loads(json.dumps(cfg.to_dict()))
  assert record["dilations"] == [1, 2, 4]
  assert models.ModelConfig(**record) == cfg and hash(models.ModelConfig(**record)) == hash(cfg)


def test_old_checkpoints_without_architecture_load_as_gdcnet(tmp_path):
  """A model.json written before `architecture` and `dilations` existed (as the shipped one)."""
  from gdc_jax.restoration import checkpoint
  from gdc_jax.files import formats
  cfg = models.ModelConfig(width=4, depth=1)
  params = _perturbed_params(models.make_model(cfg))
  path = checkpoint.save_model(tmp_path / "old", params, cfg, {"step": 7})
  record = formats.read_json(path / model_folder.MODEL_JSON)
  for name in ("architecture", "dilations"):
    del record["model"][name]
  formats.write_json(path / model_folder.MODEL_JSON, record)
  loaded, loaded_cfg, metadata = checkpoint.read_model(path)
  assert loaded_cfg == cfg and loaded_cfg.architecture == "gdcnet" and metadata == {"step": 7}
  jax.tree_util.tree_map(np.testing.assert_array_equal, loaded, params)
  shipped = registry.model_dir("default")
  assert checkpoint.load_model_config(shipped)[0].architecture == "gdcnet"


def test_dilated_checkpoint_round_trip(tmp_path):
  from gdc_jax.restoration import checkpoint
  cfg = models.ModelConfig(width=4, depth=2, architecture="dilated", dilations=(1, 3))
  params = _perturbed_params(models.make_model(cfg))
  checkpoint.save_model(tmp_path / "m", params, cfg)
  loaded, loaded_cfg, _ = checkpoint.read_model(tmp_path / "m", expect=cfg)
  assert loaded_cfg == cfg
  jax.tree_util.tree_map(np.testing.assert_array_equal, loaded, params)


# ----------------------------------------------------------------------------
# UNet (architecture 'unet', issue 26)


def _unet(widths=(4, 4, 4), depth=1, **kw):
  return models.ModelConfig(architecture="unet", width=widths[0], widths=widths, depth=depth, **kw)


def _numpy_perturbed(model, scale=0.1, patch=8):
  """Random params without a jitted op per leaf (fast to make for the UNet's many leaves)."""
  rng = np.random.default_rng(0)
  params = models.init_params(model, jax.random.key(0), patch=patch)
  return jax.tree_util.tree_map(
      lambda x: np.asarray(x) + np.float32(scale) * rng.standard_normal(x.shape, np.float32), params)


@pytest.mark.parametrize("widths,depth,decoder", [((4, 4, 4), 1, ()), ((2, 2, 2, 2), 1, ()),
                                                   ((2, 3, 4, 5, 6), 1, ()),
                                                   ((2, 2, 2), 1, (2, 3))])
def test_unet_radius_is_the_measured_gradient_support(widths, depth, decoder):
  """unet_radius (interval propagation) equals the support of ∂Φ(p)/∂h_g, worst over the grid."""
  config = _unet(widths, depth, bounded=False, decoder_depths=decoder)
  model = models.make_model(config)
  stride, radius = config.stride, config.radius
  size = 2 * radius + 4 * stride
  params = _numpy_perturbed(model, patch=size)
  gray = jnp.asarray(np.random.default_rng(1).uniform(0, 255, (1, size, size, 1)), jnp.float32)
  measured = 0
  for offset in range(stride):
    centre = size // 2 + offset
    grad = jax.grad(lambda g, c=centre: model.apply({"params": params}, g)[0, c, c, 0])(gray)
    rows = np.nonzero(np.abs(np.asarray(grad)[0, :, :, 0]).sum(axis=1))[0]
    measured = max(measured, centre - rows.min(), rows.max() - centre)
  assert measured == radius


def test_unet_radius_bounds_the_support_with_more_blocks():
  assert models.unet_radius(2, 2) == 48 and models.unet_radius(5, 1) == 252


def test_candidate_unet_reaches_505_px_at_a_fifth_of_gdcnet_w32_d8():
  unet = _unet((16, 32, 48, 64, 96, 128), 1)
  assert models.receptive_field(unet) == 505 and unet.stride == 32
  gdcnet = models.ModelConfig(width=32, depth=8)
  assert models.receptive_field(gdcnet) == 39


@pytest.mark.parametrize("shape", [(1, 13, 21, 1), (2, 32, 32, 1), (1, 1, 1, 1)])
def test_unet_is_a_zero_initialised_bounded_residual_of_any_side(shape):
  model = models.make_model(_unet())
  params = models.init_params(model, jax.random.key(0), patch=8)
  gray = np.random.default_rng(0).uniform(0, 255, shape).astype(np.float32)
  assert np.all(np.asarray(model.apply({"params": params}, gray)) == 0)
  out = np.asarray(model.apply({"params": _numpy_perturbed(model, scale=1.0)}, gray))
  assert out.shape == shape and np.abs(out).max() > 0.1 and np.abs(out).max() <= 0.5


def test_unet_pads_like_an_edge_padded_input():
  """Φ of a side that is no multiple of the stride = Φ of its edge-padded image, cropped."""
  model = models.make_model(_unet(bounded=False))
  params = _numpy_perturbed(model)
  gray = np.random.default_rng(0).uniform(0, 255, (1, 13, 21, 1)).astype(np.float32)
  padded = np.pad(gray, ((0, 0), (0, 3), (0, 3), (0, 0)), mode="edge")
  np.testing.assert_allclose(model.apply({"params": params}, gray),
                             model.apply({"params": params}, padded)[:, :13, :21], rtol=0,
                             atol=1e-5)


def test_unet_checkpoint_round_trip_and_json_widths(tmp_path):
  from gdc_jax.restoration import checkpoint
  cfg = _unet((4, 6, 8), 1)
  params = _numpy_perturbed(models.make_model(cfg))
  checkpoint.save_model(tmp_path / "m", params, cfg)
  loaded, loaded_cfg, _ = checkpoint.read_model(tmp_path / "m", expect=cfg)
  assert loaded_cfg == cfg and loaded_cfg.widths == (4, 6, 8)
  jax.tree_util.tree_map(np.testing.assert_array_equal, loaded, params)
  record = json.loads(json.dumps(cfg.to_dict()))
  assert record["widths"] == [4, 6, 8] and models.ModelConfig(**record) == cfg
  with pytest.raises(model_folder.CheckpointError):
    checkpoint.read_model(tmp_path / "m", expect=_unet((4, 6, 10), 1))


def test_decoder_depths_add_named_decoder_blocks_and_normalize():
  config = _unet((4, 6, 8), 1, decoder_depths=(2, 1))
  params = models.init_params(models.make_model(config), jax.random.key(0), patch=8)
  assert {"dec0_0", "dec0_1", "dec1_0"} <= set(params) and "dec1_1" not in params
  assert _unet((4, 6, 8), 2, decoder_depths=(2, 2)).decoder_depths == ()  # = depth everywhere
  assert _unet((4, 6, 8), 2, decoder_depths=(2, 2)) == _unet((4, 6, 8), 2)
  assert models.ModelConfig(decoder_depths=(3,)).decoder_depths == ()  # only UNet has them
  assert models.describe(config.to_dict()).endswith("depth 1, decoder depths (2, 1)")
  for bad in [(2,), (2, 0), (1, 2, 3)]:
    with pytest.raises(ValueError, match="decoder_depths"):
      _unet((4, 6, 8), 1, decoder_depths=bad)


def test_grown_params_compute_the_small_network_and_then_differ():
  small, large = _unet((4, 6, 8), 1), _unet((4, 6, 8), 1, decoder_depths=(2, 2))
  assert models.grown(small, large) and not models.grown(large, small)
  assert not models.grown(small, _unet((4, 6, 10), 1, decoder_depths=(2, 2)))
  small_params = _numpy_perturbed(models.make_model(small))
  fresh = _numpy_perturbed(models.make_model(large))
  params = models.grow_params(fresh, small_params)
  np.testing.assert_array_equal(params["dec0_0"]["conv0"]["kernel"],
                                small_params["dec0_0"]["conv0"]["kernel"])
  assert not np.any(params["dec0_1"]["conv1"]["kernel"])
  np.testing.assert_array_equal(params["dec0_1"]["conv0"]["kernel"],
                                fresh["dec0_1"]["conv0"]["kernel"])
  gray = np.random.default_rng(0).uniform(0, 255, (1, 20, 12, 1)).astype(np.float32)
  want = models.make_model(small).apply({"params": small_params}, gray)
  np.testing.assert_array_equal(models.make_model(large).apply({"params": params}, gray), want)
  assert np.abs(np.asarray(models.make_model(large).apply({"params": fresh}, gray)) - want).max() > 0
  with pytest.raises(ValueError, match="lacks"):
    models.grow_params(small_params, params)
  other = _numpy_perturbed(models.make_model(_unet((4, 6, 10), 1, decoder_depths=(2, 2))))
  with pytest.raises(ValueError, match="shape"):
    models.grow_params(other, small_params)


def test_flat_architectures_store_no_widths():
  assert models.ModelConfig(widths=(4, 8)).widths == ()
  assert models.ModelConfig().stride == 1
