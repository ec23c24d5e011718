"""The measurements of benchmarks.run: matmul limit, inference, UNet, train step, data generation.

Every function returns a list of result rows (plain dicts, JSON-ready). Rows
of one measurement carry the same 'name' for both frameworks, so
:func:`benchmarks.report.add_ratios` can pair them.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import numpy as np

from benchmarks import flops as flops_lib
from benchmarks import torch_peer
from benchmarks.timing import PeakRss, time_calls


def thread_count() -> int:
  """CPUs this process may run on (JAX's CPU client uses them all)."""
  return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def setup_torch(threads: int):
  """torch with `threads` intra-op threads, or None when it is not installed."""
  if not torch_peer.available():
    return None
  import torch  # pylint: disable=g-import-not-at-top
  torch.set_num_threads(threads)
  return torch


def _row(part: str, name: str, framework: str, timing, flops: int | None = None,
         **extra) -> dict[str, Any]:
  row = {"part": part, "name": name, "framework": framework, **timing.to_dict(), **extra}
  if flops is not None:
    row["flops"] = int(flops)
    row["gflops_per_s"] = flops / timing.median_s / 1e9
  return row


def _rss(peak: PeakRss) -> dict[str, Any]:
  """Peak resident memory during the timed calls, and its rise above the start (bytes)."""
  if peak.peak_bytes is None:
    return {}
  return {"peak_rss_bytes": peak.peak_bytes, "rss_rise_bytes": peak.peak_bytes - peak.start_bytes}


# ----------------------------------------------------------------------------
# (e) the limit


def bench_matmul(n: int, repeats: int, torch=None) -> list[dict]:
  """float32 n × n matmul rate with jax (jit), numpy and torch (if given)."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top

  rng = np.random.default_rng(0)
  a, b = (rng.standard_normal((n, n), dtype=np.float32) for _ in range(2))
  flops = flops_lib.matmul_flops(n)
  rows = []
  matmul = jax.jit(jnp.matmul)
  ja, jb = jnp.asarray(a), jnp.asarray(b)
  rows.append(_row("matmul", f"matmul {n}", "jax",
                   time_calls(lambda: matmul(ja, jb).block_until_ready(), repeats), flops))
  rows.append(_row("matmul", f"matmul {n}", "numpy", time_calls(lambda: a @ b, repeats), flops))
  if torch is not None:
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    rows.append(_row("matmul", f"matmul {n}", "torch", time_calls(lambda: ta @ tb, repeats), flops))
  return rows


# ----------------------------------------------------------------------------
# (a) inference


def bench_params(config, seed: int = 0):
  """Params of a ModelConfig's network with a non-zero output conv (so Φ is not trivially 0)."""
  import jax  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top

  params = models.init_params(models.make_model(config), jax.random.key(seed), patch=8)
  out = dict(params["output"])
  out["kernel"] = 0.01 * jax.random.normal(jax.random.key(seed + 1), out["kernel"].shape)
  return dict(params, output=out)


def tiling_plan(height: int, width_px: int, config, tile: int, batch_size: int) -> dict:
  """Windows gdc_jax.restoration.inference.tiled_restore runs for one image, and the pixels it computes."""
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top

  # restore plans the image padded to the network's stride (UNet; 1 for the flat nets).
  stride = inference.as_model_config(config).stride
  height, width_px = (-(-side // stride) * stride for side in (height, width_px))
  plan = inference.plan_windows(height, width_px, config, tile, batch_size)
  calls = -(-plan.windows // plan.batch_size)
  return {"rows": plan.rows, "cols": plan.cols, "win_h": plan.win_h, "win_w": plan.win_w,
          "windows": plan.windows, "batch_size": plan.batch_size, "calls": calls,
          "computed_px": calls * plan.batch_size * plan.win_h * plan.win_w}


def torch_restore(model, gray: np.ndarray, config, tile: int, batch_size: int) -> np.ndarray:
  """gdc_jax.restoration.inference.tiled_restore (its windows, batches and clip) with the torch peer as Φ."""
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top
  return inference.tiled_restore(gray, None, config, tile=tile, batch_size=batch_size,
                           apply_fn=lambda _, windows: torch_peer.apply_nhwc(model, windows))


def make_torch_peer(config, params):
  """The torch peer of `config`'s network with `params` copied in, channels-last, in eval mode."""
  peer = torch_peer.to_channels_last(torch_peer.make_peer(config).eval())
  torch_peer.load_flax_params(peer, params)
  return peer


def inference_configs(widths, depth: int, architectures=("gdcnet",), dilations=(1, 2, 4, 8)):
  """The ModelConfigs bench_inference times: every architecture at every width."""
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  return [models.ModelConfig(width=width, depth=depth, architecture=architecture,
                             dilations=dilations)
          for width in widths for architecture in architectures]


def bench_inference(sizes, configs, tile: int, batch_size: int, repeats: int,
                    big_repeats: int, torch=None, big_px: int = 4_000_000) -> list[dict]:
  """Megapixels/s of gdc_jax.restoration.inference.tiled_restore (and of the torch peer on the same windows).

  configs: ModelConfigs (see inference_configs). Images of more than
  `big_px` pixels are timed `big_repeats` times; every measurement is warmed
  up on one window batch (compiles the same shape). The architectures have
  the same counted FLOPs at equal width and depth (benchmarks/flops.py).
  """
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top

  rows = []
  for config in configs:
    width, depth = config.width, config.depth
    params = bench_params(config)
    peer = None if torch is None else make_torch_peer(config, params)
    for height, width_px in sizes:
      gray = np.random.default_rng(height * width_px).integers(0, 256, (height, width_px))
      gray = gray.astype(np.float32)
      plan = tiling_plan(height, width_px, config, tile, batch_size)
      # One batch of windows of the timed shape: compiles (JAX) or primes (oneDNN) that shape.
      warm = np.stack([gray[:plan["win_h"], :plan["win_w"]]] * plan["batch_size"])
      count = big_repeats if height * width_px > big_px else repeats
      useful = flops_lib.gdcnet_forward_flops(width, depth, height, width_px)
      executed = flops_lib.gdcnet_forward_flops(width, depth, plan["win_h"], plan["win_w"],
                                                plan["calls"] * plan["batch_size"])
      prefix = "" if config.architecture == "gdcnet" else f"{config.architecture} "
      name = f"infer {prefix}w{width} {width_px}x{height}"
      common = dict(architecture=config.architecture, dilations=list(config.dilations),
                    width=width, depth=depth, size=[height, width_px], tile=tile,
                    batch_size=plan["batch_size"], windows=plan["windows"],
                    window=[plan["win_h"], plan["win_w"]], executed_flops=executed)
      run = lambda: inference.tiled_restore(gray, params, config, tile=tile, batch_size=batch_size)  # pylint: disable=cell-var-from-loop
      inference.tiled_restore(warm, params, config, tile=tile, batch_size=batch_size)
      with PeakRss() as rss:
        timing = time_calls(run, count, warmup=0)  # the warm call compiled the window shape
      rows.append(_row("inference", name, "jax", timing, useful,
                       mpx_per_s=height * width_px / timing.median_s / 1e6,
                       executed_gflops_per_s=executed / timing.median_s / 1e9,
                       **_rss(rss), **common))
      if peer is not None:
        run_peer = lambda: torch_restore(peer, gray, config, tile, batch_size)  # pylint: disable=cell-var-from-loop
        torch_peer.apply_nhwc(peer, warm[..., None])
        with PeakRss() as rss:
          timing = time_calls(run_peer, count, warmup=0)
        rows.append(_row("inference", name, "torch", timing, useful,
                         mpx_per_s=height * width_px / timing.median_s / 1e6,
                         executed_gflops_per_s=executed / timing.median_s / 1e9,
                         **_rss(rss), **common))
  return rows


# ----------------------------------------------------------------------------
# (f) the UNet against GDCNet and against its torch peer


def unet_model_config(config_name: str = "unet", widths=None, depth: int | None = None):
  """The ModelConfig of experiments/configs/<config_name>.py, with widths and depth overridden
  where given (width follows widths[0])."""
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  config = models.ModelConfig.from_config(_config(config_name))
  if config.architecture != "unet":
    raise ValueError(f"experiments/configs/{config_name}.py has architecture "
                     f"{config.architecture!r}, not 'unet'")
  widths = config.widths if widths is None else tuple(int(c) for c in widths)
  depth = config.depth if depth is None else int(depth)
  decoder = config.decoder_depths if len(widths) == len(config.widths) else ()
  return dataclasses.replace(config, widths=widths, width=widths[0], depth=depth,
                             decoder_depths=decoder)


def recorded_calls(gray: np.ndarray, config, tile: int, batch_size: int) -> list[tuple]:
  """Shapes [B, h, w, 1] of the window batches tiled_restore hands its network for `gray`.

  A dry run through tiled_restore with a recording apply_fn (Φ = 0, no
  network), so the windows are whatever the restore pipeline chooses
  (padding to the UNet's stride included), not a copy of its rules.
  """
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top

  shapes = []

  def record(_, windows):
    shapes.append(tuple(windows.shape))
    return np.zeros(windows.shape, np.float32)

  inference.tiled_restore(gray, None, config, tile=tile, batch_size=batch_size, apply_fn=record)
  return shapes


def _unet_name(config) -> str:
  c = config.widths
  decoder = "".join(map(str, config.decoder_depths))
  return f"unet {c[0]}-{c[-1]} L{len(c) - 1} d{config.depth}" + (f" m{decoder}" if decoder else "")


def bench_unet(sizes, unet_config, reference_config, tile: int, batch_size: int, repeats: int,
               big_repeats: int, torch=None, big_px: int = 4_000_000) -> list[dict]:
  """Restore time of the UNet against GDCNet (reference_config) and against the UNet's torch peer.

  Per size, in one process, one after the other: the reference GDCNet
  (JAX), the UNet (JAX) and the UNet's torch peer on exactly the windows
  and batches of tiled_restore (its apply_fn). The UNet rows carry
  'reference', the name of the GDCNet row of their size, for
  benchmarks.report.add_reference_ratios; the JAX and torch UNet rows share
  a name for add_ratios. Medians of `repeats` calls (`big_repeats` above
  `big_px` pixels) after a warm-up call on one batch of the timed window shape.
  """
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top

  nets = [(reference_config, f"w{reference_config.width} d{reference_config.depth}", False),
          (unet_config, _unet_name(unet_config), torch is not None)]
  prepared = []
  for config, label, with_torch in nets:
    params = bench_params(config)
    peer = make_torch_peer(config, params) if with_torch else None
    prepared.append((config, label, params, peer))
  rows = []
  for height, width_px in sizes:
    gray = np.random.default_rng(height * width_px).integers(0, 256, (height, width_px))
    gray = gray.astype(np.float32)
    count = big_repeats if height * width_px > big_px else repeats
    reference_name = None
    for config, label, params, peer in prepared:
      shapes = recorded_calls(gray, config, tile, batch_size)
      batch, win_h, win_w = shapes[0][:3]
      name = f"infer {label} {width_px}x{height}"
      useful = flops_lib.flops_per_pixel(config) * height * width_px
      executed = flops_lib.forward_flops(config, win_h, win_w, batch * len(shapes))
      common = dict(architecture=config.architecture, widths=list(config.widths),
                    width=config.width, depth=config.depth, size=[height, width_px], tile=tile,
                    batch_size=batch, calls=len(shapes), window=[win_h, win_w],
                    radius=config.radius, executed_flops=executed)
      if reference_name is not None:
        common["reference"] = reference_name
      restores = {"jax": functools.partial(inference.tiled_restore, gray, params, config,
                                           tile=tile, batch_size=batch_size)}
      # Warm-up on one batch of windows of the timed shape: compiles (JAX) or primes (oneDNN)
      # it. The windows go in as images (a window larger than the image is the image padded
      # to the stride, and its crop pads alike).
      inference.tiled_restore(np.stack([gray[:win_h, :win_w]] * batch), params, config,
                              tile=tile, batch_size=batch_size)
      if peer is not None:
        restores["torch"] = functools.partial(torch_restore, peer, gray, config, tile, batch_size)
        torch_peer.apply_nhwc(peer, np.zeros(shapes[0], np.float32))
      for framework, restore in restores.items():
        with PeakRss() as rss:
          timing = time_calls(restore, count, warmup=0)
        rows.append(_row("unet", name, framework, timing, useful,
                         mpx_per_s=height * width_px / timing.median_s / 1e6,
                         executed_gflops_per_s=executed / timing.median_s / 1e9,
                         **_rss(rss), **common))
      reference_name = reference_name or name
  return rows


# ----------------------------------------------------------------------------
# (b) train step


def _config(name: str):
  import importlib  # pylint: disable=g-import-not-at-top
  return importlib.import_module(f"experiments.configs.{name}").get_config()


def _train_batch(batch: int, patch: int, seed: int = 0) -> dict[str, np.ndarray]:
  from gdc_jax.core import quantize  # pylint: disable=g-import-not-at-top

  rng = np.random.default_rng(seed)
  truth = rng.uniform(0, quantize.MAX_LEVEL_8BIT, (batch, patch, patch, 1)).astype(np.float32)
  return {"gray": np.round(truth), "truth": truth,
          "mask": (rng.random((batch, patch, patch, 1)) < 0.9).astype(np.float32)}


def bench_train(config_names, repeats: int, torch=None) -> list[dict]:
  """Pixels/s of gdc_jax.training.train's jitted train_step (and a torch Adam step of the same net)."""
  import jax  # pylint: disable=g-import-not-at-top
  from jax.sharding import NamedSharding, PartitionSpec as P  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  from gdc_jax.training import train  # pylint: disable=g-import-not-at-top

  rows = []
  for config_name in config_names:
    config = _config(config_name)
    model = models.make_model(config)
    optimizer = train.make_optimizer(config)
    mesh = train.make_mesh()
    step = train.jit_train_step(config, model, optimizer, mesh)
    holder = {"state": train.create_train_state(jax.random.key(0), model, optimizer,
                                                patch=config.patch)}
    batch_np = _train_batch(config.batch, config.patch)
    batch = train.shard_full_batch(batch_np, NamedSharding(mesh, P(train.DATA_AXIS)))

    def run():
      holder["state"], metrics = step(holder["state"], batch)
      jax.block_until_ready((holder["state"], metrics))

    pixels = config.batch * config.patch ** 2
    flops = flops_lib.train_flops(models.ModelConfig.from_config(config), config.patch,
                                  config.batch)
    name = f"train {config_name} (w{config.width} d{config.depth} {config.batch}x{config.patch}²)"
    common = dict(config=config_name, width=config.width, depth=config.depth,
                  batch=config.batch, patch=config.patch)
    timing = time_calls(run, repeats, warmup=2)
    rows.append(_row("train", name, "jax", timing, flops,
                     pixels_per_s=pixels / timing.median_s, **common))
    if torch is not None:
      timing = _time_torch_train(torch, config, repeats, batch_np)
      rows.append(_row("train", name, "torch", timing, flops,
                       pixels_per_s=pixels / timing.median_s, loss="height (MSE)", **common))
  return rows


def _time_torch_train(torch, config, repeats: int, batch_np: dict):
  """Adam step of the torch peer on a masked height MSE (the convolutions dominate any loss)."""
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  model = torch_peer.to_channels_last(torch_peer.make_peer(models.ModelConfig.from_config(config)))
  optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, betas=(config.adam_b1,
                               config.adam_b2), eps=config.adam_eps)
  nchw = lambda x: torch.from_numpy(x).permute(0, 3, 1, 2).contiguous(  # pylint: disable=unnecessary-lambda-assignment
      memory_format=torch.channels_last)
  gray, truth, mask = nchw(batch_np["gray"]), nchw(batch_np["truth"]), nchw(batch_np["mask"])

  def run():
    optimizer.zero_grad(set_to_none=True)
    residual = model(gray)
    loss = torch.sum(mask * (gray + residual - truth) ** 2) / torch.clamp(mask.sum(), min=1.0)
    loss.backward()
    optimizer.step()

  return time_calls(run, repeats, warmup=2)


# ----------------------------------------------------------------------------
# (c) data generation


def bench_datagen(resolution: int, spp: int, repeats: int, seed: int = 0) -> list[dict]:
  """Seconds per sample: the mitsuba render and the bas-relief, separately."""
  from data_gen import basrelief  # pylint: disable=g-import-not-at-top
  from data_gen import render as render_lib  # pylint: disable=g-import-not-at-top
  from data_gen import scene as scene_lib  # pylint: disable=g-import-not-at-top
  from data_gen import shapes as shapes_lib  # pylint: disable=g-import-not-at-top

  source = shapes_lib.make_source(None)
  scene = scene_lib.make_scene(source, seed, 0, 1)
  posed = render_lib.pose_scene(source, scene)
  renderer = render_lib.Renderer(posed)
  camera = scene_lib.frame_camera(posed.points, scene["views"][0])
  holder = {}

  def render():
    holder["image"] = renderer.render(camera, resolution, spp, seed=scene["render_seed"])

  def relief():
    image = holder["image"]
    basrelief.relief_from_normals(image.normals, image.coverage, image.depth, image.pixel_size)

  common = dict(resolution=resolution, spp=spp, variant=renderer.variant)
  name = f"datagen {resolution}² spp {spp}"
  return [_row("datagen", name + " render", "numpy+mitsuba", time_calls(render, repeats), **common),
          _row("datagen", name + " basrelief", "numpy+mitsuba", time_calls(relief, repeats),
               **common)]
