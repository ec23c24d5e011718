"""benchmarks/: FLOP counts, timing, report and JSON, the torch peer (fast)."""

import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import flops
from benchmarks import report
from benchmarks import run as run_lib
from benchmarks import suite
from benchmarks import timing
from benchmarks import torch_peer
from gdc_jax.core import models


def test_forward_flops_match_a_hand_count_for_a_tiny_net():
  # width 2, depth 1, 4×5 pixels: head 1→2, conv0, conv1, body 2→2, output 2→1.
  per_pixel = 2 * 9 * (1 * 2 + 3 * 2 * 2 + 2 * 1)  # = 288
  assert flops.gdcnet_forward_flops(2, 1, 4, 5) == per_pixel * 20 == 5760
  assert flops.gdcnet_forward_flops(2, 1, 4, 5, batch=3) == 3 * 5760


def test_train_flops_are_three_passes_less_the_head_input_gradient():
  forward = flops.gdcnet_forward_flops(2, 1, 4, 4, batch=2)
  assert flops.gdcnet_train_flops(2, 1, 4, 2) == 3 * forward - 2 * (2 * 9 * 1 * 2 * 16)


def test_forward_flops_match_xla_cost_analysis():
  model = models.GDCNet(width=4, depth=1)
  params = models.init_params(model, jax.random.key(0), patch=8)
  compiled = jax.jit(lambda p, x: model.apply({"params": p}, x)).lower(
      params, np.zeros((1, 16, 16, 1), np.float32)).compile()
  cost = compiled.cost_analysis()
  cost = cost[0] if isinstance(cost, (list, tuple)) else cost
  counted = flops.gdcnet_forward_flops(4, 1, 16, 16)
  # XLA skips the taps that fall on the zero padding ((3·16 − 2)/(3·16) of them
  # per axis are inside) and adds the elementwise ops (bias, relu, skips, tanh).
  inside = counted * (46 / 48) ** 2
  assert inside <= cost["flops"] <= 1.1 * inside


def test_timing_reports_median_and_spread():
  calls = []
  t = timing.time_calls(lambda: calls.append(1), repeats=3, warmup=2)
  assert len(calls) == 5 and t.repeats == 3 and t.warmup == 2
  assert t.min_s <= t.median_s <= t.max_s
  assert t.to_dict()["spread"] == pytest.approx((t.max_s - t.min_s) / t.median_s)


def _rows():
  t = timing.Timing(median_s=2.0, min_s=1.9, max_s=2.2, repeats=3, warmup=1)
  fast = timing.Timing(median_s=1.0, min_s=1.0, max_s=1.0, repeats=3, warmup=1)
  return [suite._row("matmul", "matmul 8", "jax", fast, flops=100e9),
          suite._row("inference", "infer", "jax", fast, flops=50e9, mpx_per_s=1.0),
          suite._row("inference", "infer", "torch", t, flops=50e9, mpx_per_s=0.5)]


def test_ratios_against_the_limit_and_the_peer():
  rows = _rows()
  limit = report.matmul_limit(rows)
  assert limit == pytest.approx(100.0)
  report.add_ratios(rows, limit)
  jax_row, torch_row = rows[1], rows[2]
  assert jax_row["fraction_of_limit"] == pytest.approx(0.5)
  assert torch_row["fraction_of_limit"] == pytest.approx(0.25)
  assert jax_row["time_ratio_vs_torch"] == pytest.approx(0.5)
  assert "time_ratio_vs_torch" not in torch_row
  table = report.format_table(rows)
  assert "infer" in table and "0.50" in table and "50%" in table


def test_json_writer_round_trip(tmp_path):
  rows = report.add_ratios(_rows(), 100.0)
  path = report.write_json(tmp_path / "sub" / "bench.json", {"threads": 2, "arr": np.arange(2)},
                           rows, ["a note"])
  data = json.loads(path.read_text())
  assert data["machine"] == {"threads": 2, "arr": [0, 1]}
  assert data["notes"] == ["a note"]
  assert data["results"][1]["time_ratio_vs_torch"] == pytest.approx(0.5)
  assert data["results"][0]["spread"] == 0.0


def test_sizes_are_width_by_height_and_quick_fills_defaults():
  assert run_lib.parse_sizes("3600x2500,64x32") == [(2500, 3600), (32, 64)]
  args = run_lib.parse_args(["--quick", "--widths", "4"])
  assert args.widths == "4" and args.depth == run_lib.QUICK["depth"]
  assert args.tile == run_lib.QUICK["tile"]


def test_tiling_plan_counts_the_windows_restore_runs():
  plan = suite.tiling_plan(100, 40, models.ModelConfig(depth=1), tile=64, batch_size=4)
  # Two windows of 55 rows (shrunk from the tile as restore does, halo 5) and 40 columns.
  assert (plan["win_h"], plan["win_w"]) == (55, 40)
  # Two windows: one call of two, not a call of four padded with copies.
  assert plan["windows"] == 2 and plan["calls"] == 1 and plan["batch_size"] == 2
  assert plan["computed_px"] == 2 * 55 * 40


def test_peak_rss_sees_a_large_allocation():
  with timing.PeakRss(interval_s=0.005) as peak:
    block = np.ones(64 * 2 ** 20 // 8)  # 64 MiB, touched
    time.sleep(0.05)
    del block
  if peak.start_bytes is None:
    pytest.skip("no /proc/self/statm on this platform")
  assert peak.peak_bytes - peak.start_bytes >= 48 * 2 ** 20


def test_run_without_torch_notes_the_skip(tmp_path):
  args = run_lib.parse_args(["--quick", "--parts", "matmul", "--no_torch", "--repeats", "1",
                             "--matmul_n", "32"])
  result = run_lib.run(args)
  assert any("PyTorch peer skipped" in n for n in result["notes"])
  assert {r["framework"] for r in result["results"]} == {"jax", "numpy"}


def _tiny_params(width=4, depth=2, dilations=()):
  model = models.make_model(models.ModelConfig(
      width=width, depth=depth, architecture="dilated" if dilations else "gdcnet",
      dilations=dilations))
  params = models.init_params(model, jax.random.key(0), patch=8)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(1), len(leaves))
  leaves = [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
  return model, jax.tree_util.tree_unflatten(tree, leaves)


@pytest.mark.skipif(not torch_peer.available(), reason="torch not installed (bench extra)")
@pytest.mark.parametrize("dilations", [(), (1, 3)])
def test_torch_peer_matches_the_jax_model_with_copied_weights(dilations):
  model, params = _tiny_params(dilations=dilations)
  gray = np.random.default_rng(0).uniform(0, 255, (2, 12, 9, 1)).astype(np.float32)
  expected = np.asarray(model.apply({"params": params}, gray))
  peer = torch_peer.to_channels_last(torch_peer.make_model(4, 2, dilations=dilations).eval())
  torch_peer.load_flax_params(peer, params)
  np.testing.assert_allclose(torch_peer.apply_nhwc(peer, gray), expected, rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch_peer.available(), reason="torch not installed (bench extra)")
def test_torch_tiled_restore_matches_gdc_jax_restore():
  from gdc_jax.restoration import inference
  model, params = _tiny_params(depth=1)
  config = models.ModelConfig(width=4, depth=1)
  gray = np.random.default_rng(1).integers(0, 256, (70, 50)).astype(np.float32)
  peer = torch_peer.to_channels_last(torch_peer.make_model(4, 1).eval())
  torch_peer.load_flax_params(peer, params)
  expected = inference.tiled_restore(gray, params, config, tile=48, batch_size=3)
  np.testing.assert_allclose(suite.torch_restore(peer, gray, config, 48, 3), expected, atol=1e-4)


def test_torch_restore_runs_restores_loop_with_the_peer_as_phi(monkeypatch):
  """Without torch: a stand-in peer (the Flax net itself) gives restore's output exactly."""
  from gdc_jax.restoration import inference
  model, params = _tiny_params(depth=1)
  config = models.ModelConfig(width=4, depth=1)
  monkeypatch.setattr(torch_peer, "apply_nhwc",
                      lambda peer, x: np.asarray(model.apply({"params": params}, x)))
  gray = np.random.default_rng(1).integers(0, 256, (70, 50)).astype(np.float32)
  expected = inference.tiled_restore(gray, params, config, tile=48, batch_size=3)
  np.testing.assert_allclose(suite.torch_restore(None, gray, config, 48, 3), expected, atol=1e-5)


def test_inference_rows_time_both_architectures_and_their_ratio():
  configs = suite.inference_configs([4], 1, ("gdcnet", "dilated"), (1, 2))
  assert [c.architecture for c in configs] == ["gdcnet", "dilated"]
  rows = report.add_ratios(suite.bench_inference([(24, 20)], configs, tile=64, batch_size=1,
                                                 repeats=1, big_repeats=1))
  assert [r["name"] for r in rows] == ["infer w4 20x24", "infer dilated w4 20x24"]
  assert "time_ratio_vs_gdcnet" not in rows[0]
  assert rows[1]["time_ratio_vs_gdcnet"] == pytest.approx(rows[1]["median_s"] / rows[0]["median_s"])
  assert rows[0]["flops"] == rows[1]["flops"]  # same counted FLOPs at equal width and depth
  assert "vs gdcnet" in report.format_table(rows)


def test_architectures_and_dilations_flags():
  args = run_lib.parse_args(["--quick", "--architectures", "dilated", "--dilations", "1,3"])
  assert args.architectures == "dilated" and run_lib.parse_dilations(args) == (1, 3)
  from experiments.configs import default
  assert run_lib.parse_dilations(run_lib.parse_args([])) == tuple(default.get_config().dilations)


# ----------------------------------------------------------------------------
# UNet (issue 26): FLOPs, torch peer, the unet part of benchmarks.run

_UNET = dict(architecture="unet", widths=(4, 6, 8), width=4, depth=2)
_UNET_DEEP = dict(_UNET, depth=1, decoder_depths=(3, 2))  # unequal encoder and decoder blocks


def _conv_flops_of_jaxpr(jaxpr) -> int:
  """2·(output elements)·kh·kw·C_in of every convolution in a traced program: an independent
  count from the shapes the network actually convolves."""
  total = 0
  for eqn in jaxpr.eqns:
    if eqn.primitive.name == "conv_general_dilated":
      kernel = eqn.invars[1].aval.shape  # HWIO
      total += 2 * int(np.prod(eqn.outvars[0].aval.shape)) * int(np.prod(kernel[:-1]))
    for value in eqn.params.values():
      inner = getattr(value, "jaxpr", None)
      if inner is not None:
        total += _conv_flops_of_jaxpr(getattr(inner, "jaxpr", inner))
  return total


@pytest.mark.parametrize("fields", [_UNET, _UNET_DEEP], ids=["depth2", "decoder_depths"])
def test_unet_forward_flops_equal_the_traced_convolutions(fields):
  config = models.ModelConfig(**fields)
  model = models.make_model(config)
  params = models.init_params(model, jax.random.key(0), patch=8)
  gray = np.zeros((2, 37, 45, 1), np.float32)  # padded to 40 × 48 (stride 4)
  jaxpr = jax.make_jaxpr(lambda p, x: model.apply({"params": p}, x))(params, gray)
  counted = flops.unet_forward_flops(config.widths, config.depth, 37, 45, batch=2,
                                     decoder_depths=config.decoder_depths)
  assert _conv_flops_of_jaxpr(jaxpr.jaxpr) == counted
  assert counted == 2 * 40 * 48 * flops.unet_flops_per_pixel(config.widths, config.depth,
                                                             config.decoder_depths)
  assert flops.forward_flops(config, 37, 45, 2) == counted


def _xla_flops(fn, *args) -> float:
  cost = jax.jit(fn).lower(*args).compile().cost_analysis()
  return (cost[0] if isinstance(cost, (list, tuple)) else cost)["flops"]


def test_unet_forward_and_train_flops_match_xla_cost_analysis():
  config = models.ModelConfig(**_UNET)
  model = models.make_model(config)
  params = models.init_params(model, jax.random.key(0), patch=8)
  gray = np.zeros((1, 32, 32, 1), np.float32)
  def forward_fn(p, x):
    return model.apply({"params": p}, x)

  forward = _xla_flops(forward_fn, params, gray)
  train = _xla_flops(jax.grad(lambda p, x: jnp.sum(forward_fn(p, x) ** 2)), params, gray)
  # Within 10%: XLA skips the taps that fall on the zero padding (a 3×3 conv on an
  # 8-pixel side keeps (3·8 − 2)/(3·8) of them per axis), adds the elementwise ops, and
  # differentiates the same convolutions (kernel and input gradients, not the head's input).
  assert 0.9 <= forward / flops.unet_forward_flops(config.widths, 2, 32, 32) <= 1.1
  assert 0.9 <= train / flops.unet_train_flops(config.widths, 2, 32, 1) <= 1.1


def test_unet_per_pixel_count_of_the_candidate_is_under_a_quarter_of_gdcnet_w32_d8():
  # Golden values of the module doc; they change only with the count's conventions.
  widths = (16, 32, 48, 64, 96, 128)
  assert flops.unet_flops_per_pixel(widths, 1) == 61744
  assert flops.gdcnet_flops_per_pixel(32, 8) == 314496
  assert flops.unet_vs_gdcnet(widths, 1) == pytest.approx(0.19633, abs=1e-5)
  assert flops.unet_vs_gdcnet(widths, 1) <= flops.UNET_FLOPS_TARGET
  assert flops.unet_train_flops(widths, 1, 192, 4) == 4 * 192 ** 2 * (3 * 61744 - 18 * 16)
  from experiments.configs import unet
  config = models.ModelConfig.from_config(unet.get_config())
  assert flops.flops_per_pixel(config) == 61744
  from experiments.configs import unet_deep
  deep = models.ModelConfig.from_config(unet_deep.get_config())
  assert flops.flops_per_pixel(deep) == 78448 and models.receptive_field(deep) == 557
  assert flops.flops_per_pixel(deep) / flops.gdcnet_flops_per_pixel() <= flops.UNET_FLOPS_TARGET


def test_same_padding_follows_tf_same():
  assert torch_peer.same_padding(16, 3, 2) == (0, 1)  # even side, stride 2: only after
  assert torch_peer.same_padding(15, 3, 2) == (1, 1)
  assert torch_peer.same_padding(15, 3, 1) == (1, 1)
  assert torch_peer.same_padding(8, 1, 1) == (0, 0)


def _tiny_unet_params(config, gray=None, seed=0):
  """Random params (all leaves perturbed) whose output conv is scaled so that Φ of `gray`
  [B, H, W, 1] (default: a random 32² map) is neither saturated nor near 0."""
  model = models.make_model(config)
  params = models.init_params(model, jax.random.key(seed), patch=8)
  leaves, tree = jax.tree_util.tree_flatten(params)
  keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
  params = jax.tree_util.tree_unflatten(
      tree, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
  if gray is None:
    gray = np.random.default_rng(seed).uniform(0, 255, (1, 32, 32, 1)).astype(np.float32)
  raw = models.make_model(models.ModelConfig(**{**config.to_dict(), "bounded": False}))
  scale = float(np.std(raw.apply({"params": params}, gray)))
  output = jax.tree_util.tree_map(lambda x: x * (0.3 / scale), params["output"])
  return model, {**params, "output": output}


@pytest.mark.skipif(not torch_peer.available(), reason="torch not installed (bench extra)")
@pytest.mark.parametrize("shape,fields", [((2, 32, 32, 1), _UNET), ((1, 37, 45, 1), _UNET),
                                          ((1, 5, 3, 1), _UNET), ((1, 37, 45, 1), _UNET_DEEP)])
def test_torch_unet_matches_the_jax_unet_with_copied_weights(shape, fields):
  config = models.ModelConfig(**fields)
  gray = np.random.default_rng(2).uniform(0, 255, shape).astype(np.float32)
  model, params = _tiny_unet_params(config, gray)
  expected = np.asarray(model.apply({"params": params}, gray))
  assert 0.01 < np.abs(expected).mean() and np.abs(expected).max() < 0.49  # tanh not saturated
  peer = suite.make_torch_peer(config, params)
  np.testing.assert_allclose(torch_peer.apply_nhwc(peer, gray), expected, rtol=1e-4, atol=1e-4)


@pytest.mark.skipif(not torch_peer.available(), reason="torch not installed (bench extra)")
def test_torch_unet_tiled_restore_matches_gdc_jax_restore():
  from gdc_jax.restoration import inference
  config = models.ModelConfig(**_UNET)
  _, params = _tiny_unet_params(config)
  gray = np.random.default_rng(1).integers(0, 256, (150, 70)).astype(np.float32)
  expected = inference.tiled_restore(gray, params, config, tile=112, batch_size=2)
  peer = suite.make_torch_peer(config, params)
  np.testing.assert_allclose(suite.torch_restore(peer, gray, config, 112, 2), expected,
                             atol=1e-4)


@pytest.mark.skipif(not torch_peer.available(), reason="torch not installed (bench extra)")
def test_load_flax_params_refuses_a_different_tree():
  config = models.ModelConfig(**_UNET)
  _, params = _tiny_unet_params(config)
  peer = torch_peer.make_unet((4, 6), depth=2)
  with pytest.raises(ValueError, match="no torch peer"):
    torch_peer.load_flax_params(peer, params)


@pytest.mark.parametrize("config", [models.ModelConfig(depth=1), models.ModelConfig(**_UNET)],
                         ids=["gdcnet", "unet"])
def test_recorded_calls_are_the_windows_of_the_plan(config):
  gray = np.zeros((150, 70), np.float32)
  plan = suite.tiling_plan(150, 70, config, tile=112, batch_size=4)
  shapes = suite.recorded_calls(gray, config, tile=112, batch_size=4)
  assert plan["windows"] > 1
  assert shapes == [(plan["batch_size"], plan["win_h"], plan["win_w"], 1)] * plan["calls"]


def test_unet_rows_time_it_against_gdcnet_and_carry_the_ratio():
  unet = models.ModelConfig(architecture="unet", widths=(4, 8), width=4, depth=1)
  reference = models.ModelConfig(width=4, depth=1)
  rows = report.add_ratios(suite.bench_unet([(24, 20)], unet, reference, tile=64, batch_size=1,
                                            repeats=1, big_repeats=1))
  assert [r["name"] for r in rows] == ["infer w4 d1 20x24", "infer unet 4-8 L1 d1 20x24"]
  assert {r["part"] for r in rows} == {"unet"}
  gdcnet, unet_row = rows
  assert unet_row["reference"] == gdcnet["name"] and "reference" not in gdcnet
  assert unet_row["time_ratio_vs_gdcnet"] == pytest.approx(unet_row["median_s"] / gdcnet["median_s"])
  assert unet_row["flops"] == flops.unet_flops_per_pixel((4, 8), 1) * 24 * 20
  # One 24 × 20 window, which UNet pads to 24 × 20 (stride 2) inside the network.
  assert unet_row["window"] == [24, 20] and unet_row["calls"] == 1
  assert unet_row["executed_flops"] == flops.unet_forward_flops((4, 8), 1, 24, 20)


def _unet_row(size, median_s, framework="jax"):
  t = timing.Timing(median_s=median_s, min_s=median_s, max_s=median_s, repeats=1, warmup=0)
  return suite._row("unet", f"infer unet {size}", framework, t, architecture="unet",
                    size=[size, size])


def test_unet_targets_say_met_or_missed():
  rows = report.add_ratios([_unet_row(1024, 1.2), _unet_row(1024, 1.0, "torch"),
                            _unet_row(256, 0.1), _unet_row(256, 0.2, "torch")])
  targets = report.unet_targets(rows, flops_ratio=0.2)
  by_name = {t["target"]: t for t in targets}
  assert by_name["UNet FLOPs per pixel / GDCNet w32 d8's"]["met"]
  assert by_name["UNet restore of 1024x1024 (JAX), s"]["met"]
  assert not by_name["UNet JAX / torch peer, 1024x1024"]["met"]
  assert by_name["UNet JAX / torch peer, 1024x1024"]["value"] == pytest.approx(1.2)
  assert by_name["UNet JAX / torch peer, 256x256"]["met"]
  text = report.format_targets(targets)
  assert "missed by 20%" in text and text.count("met") == 3


def test_unet_flags_default_to_the_unet_config():
  from experiments.configs import unet as unet_config
  unet, reference = run_lib.unet_configs(run_lib.parse_args([]))
  assert unet == models.ModelConfig.from_config(unet_config.get_config())
  assert (reference.architecture, reference.width, reference.depth) == ("gdcnet", 32, 8)
  unet, _ = run_lib.unet_configs(run_lib.parse_args(["--unet_widths", "8,16", "--unet_depth", "2"]))
  assert (unet.widths, unet.width, unet.depth) == ((8, 16), 8, 2)
  assert "unet" in run_lib.parse_args([]).parts.split(",")
