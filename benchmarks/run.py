"""Benchmarks of GDCNet and UNet: JAX against PyTorch and against the machine's matmul rate.

Usage:
  python -m benchmarks.run --out bench.json              # everything (tens of minutes on 2 cores)
  python -m benchmarks.run --quick                       # smoke run, seconds
  python -m benchmarks.run --parts unet --out unet.json  # issue 26: UNet vs GDCNet w32 d8 and torch
  python -m benchmarks.run --parts unet --unet_widths 16,32,64 --unet_depth 2 --sizes 1024x1024
  python -m benchmarks.run --parts inference --widths 64 --sizes 1024x1024 --tile 1024
  python -m benchmarks.run --parts inference --widths 32 --depth 8 --sizes 256x256,1024x1024
  python -m benchmarks.run --xla_flags="--xla_cpu_multi_thread_eigen=false"

Parts (--parts, comma-separated):
  matmul     (e) float32 n × n matmul with jax, numpy, torch: the limit
  inference  (a) gdc_jax.restoration.inference.tiled_restore, megapixels/s, per architecture
             (--architectures), width and size; 'vs gdcnet' is the time
             ratio of another architecture to GDCNet of the same width,
             depth and size (the restore cost per pixel)
  unet       (f) restore time of the UNet of --unet_config (experiments/configs/unet.py's
             model fields; --unet_widths, --unet_depth override them) against GDCNet
             --reference_width, --reference_depth (w32 d8, the shipped default: 'vs gdcnet')
             and against the UNet's torch peer on the same windows ('jax/torch'), per
             --sizes, in one run; then issue 26's targets (FLOPs per pixel ≤ 1/4 of
             GDCNet w32 d8's, 1024² in ≤ 1.5 s, JAX ≤ 1.0× torch), met or missed
  train      (b) the jitted train_step of experiments/configs/<name>.py, pixels/s
  datagen    (c) seconds per sample for the mitsuba render and the bas-relief
  loader     the training loader at scale (not in the default parts; minutes):
             host RSS and patches/s of the packed form against the EXR/PNG
             loader on fBm datasets of --loader_images sizes, and the patches/s
             the train step of --loader_consumed_config consumes
             (benchmarks/loader.py), e.g.
               nice -n 5 python -m benchmarks.run --parts loader --no_torch
PyTorch (d) is the peer of inference and train when it is installed (the
`bench` extra); otherwise those rows are skipped with a note.

Timings are medians over --repeats calls after warm-up; 'spread' is
(max − min)/median. Images over 4 Mpx run --big_repeats times (one call of
3600×2500 at width 64 takes minutes on 2 cores). FLOPs are counted by hand
(benchmarks/flops.py): for inference, the useful FLOPs of the image's pixels
(the overlap of tiles costs time but is not counted, 'executed_flops' has it).
XLA flags are set here, for this process only (--xla_flags), never by the
library.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

QUICK = dict(sizes="64x64,160x96", widths="8,16", depth=2, train_configs="tiny", repeats=2,
             unet_widths="4,8", unet_depth=1, reference_width=8, reference_depth=2,
             matmul_n=512, datagen_resolution=64, spp=1, tile=64, loader_images="8,16",
             loader_resolution=128, loader_steps=10, loader_train_steps=4,
             loader_consumed_config="tiny")
PARTS = ("matmul", "inference", "unet", "train", "datagen", "loader")


def parse_sizes(text: str) -> list[tuple[int, int]]:
  """'256x256,3600x2500' (width x height, as images are named) → [(height, width), ...]."""
  sizes = []
  for item in text.split(","):
    w, h = item.lower().split("x")
    sizes.append((int(h), int(w)))
  return sizes


def parse_dilations(args: argparse.Namespace) -> tuple[int, ...]:
  """--dilations '1,2,4,8' → (1, 2, 4, 8); without it, the default config's."""
  if args.dilations is None:
    from experiments.configs import default  # pylint: disable=g-import-not-at-top
    return tuple(default.get_config().dilations)
  return tuple(int(r) for r in args.dilations.split(","))


def unet_configs(args: argparse.Namespace):
  """(UNet, reference GDCNet) ModelConfigs of the unet part, from the flags."""
  from benchmarks import suite  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  widths = None if args.unet_widths is None else [int(c) for c in args.unet_widths.split(",")]
  unet = suite.unet_model_config(args.unet_config, widths, args.unet_depth)
  reference = models.ModelConfig(width=args.reference_width, depth=args.reference_depth)
  return unet, reference


def parse_args(argv=None) -> argparse.Namespace:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--parts", default="matmul,inference,unet,train,datagen")
  parser.add_argument("--sizes", default="256x256,1024x1024,3600x2500", help="WxH,...")
  parser.add_argument("--widths", default="32,64")
  parser.add_argument("--depth", type=int, default=16)
  parser.add_argument("--architectures", default="gdcnet,dilated",
                      help="gdc_jax.core.models.ARCHITECTURES to time, comma-separated")
  parser.add_argument("--dilations", default=None,
                      help="block dilations of 'dilated', e.g. 1,2,4,8 (default: "
                      "experiments/configs/default.py)")
  parser.add_argument("--unet_config", default="unet",
                      help="experiments/configs/<name>.py whose model fields the unet part times")
  parser.add_argument("--unet_widths", default=None,
                      help="override the UNet's channels per level, e.g. 16,32,64")
  parser.add_argument("--unet_depth", type=int, default=None,
                      help="override the UNet's blocks per level and side")
  parser.add_argument("--reference_width", type=int, default=32,
                      help="width of the GDCNet the unet part compares with")
  parser.add_argument("--reference_depth", type=int, default=8,
                      help="depth of the GDCNet the unet part compares with")
  parser.add_argument("--unet_tile", type=int, default=None,
                      help="window side for the unet part's restores, GDCNet's included "
                      "(default: --tile)")
  parser.add_argument("--tile", type=int, default=None,
                      help="window side for restore (default: gdc_jax.restoration.inference.DEFAULT_TILE)")
  parser.add_argument("--batch_size", type=int, default=None,
                      help="windows per call (default: gdc_jax.restoration.inference.DEFAULT_BATCH_SIZE)")
  parser.add_argument("--train_configs", default="default,tiny")
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--big_repeats", type=int, default=1)
  parser.add_argument("--matmul_n", type=int, default=4096)
  parser.add_argument("--datagen_resolution", type=int, default=1024)
  parser.add_argument("--spp", type=int, default=16)
  parser.add_argument("--loader_images", default="200,2000", help="dataset sizes, images")
  parser.add_argument("--loader_resolution", type=int, default=512)
  parser.add_argument("--loader_steps", type=int, default=1000,
                      help="batches per loader-only measurement")
  parser.add_argument("--loader_train_steps", type=int, default=200,
                      help="batches per measurement with a train step consuming them")
  parser.add_argument("--loader_train_config", default="ablation_micro",
                      help="experiments/configs/<name>.py whose model consumes the batches")
  parser.add_argument("--loader_consumed_config", default="default",
                      help="the train step whose patches/s the loader is compared with")
  parser.add_argument("--loader_tmp", default=None, help="folder for the loader's datasets")
  parser.add_argument("--no_torch", action="store_true", help="skip the PyTorch peer")
  parser.add_argument("--xla_flags", default=None, help="XLA_FLAGS for this process")
  parser.add_argument("--quick", action="store_true", help="tiny sizes and nets: a smoke run")
  parser.add_argument("--out", default=None, help="write the results as JSON here")
  args = parser.parse_args(argv)
  if args.quick:
    defaults = {a.dest: a.default for a in parser._actions}  # pylint: disable=protected-access
    for key, value in QUICK.items():
      if getattr(args, key) == defaults[key]:
        setattr(args, key, value)
  return args


def run(args: argparse.Namespace) -> dict:
  """Runs the selected parts; returns {"machine", "notes", "results", "table"}."""
  if args.xla_flags is not None:
    if "jax" in sys.modules:
      print("warning: jax already imported; --xla_flags may not take effect", file=sys.stderr)
    os.environ["XLA_FLAGS"] = args.xla_flags
  from benchmarks import report  # pylint: disable=g-import-not-at-top
  from benchmarks import suite  # pylint: disable=g-import-not-at-top
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top

  parts = [p.strip() for p in args.parts.split(",") if p.strip()]
  unknown = set(parts) - set(PARTS)
  if unknown:
    raise SystemExit(f"unknown parts {sorted(unknown)}")
  threads = suite.thread_count()
  torch = None if args.no_torch else suite.setup_torch(threads)
  notes = []
  if torch is None:
    notes.append("PyTorch peer skipped: " + ("--no_torch" if args.no_torch else
                 "torch is not installed (pip install -e '.[bench]')"))
  machine = report.machine_info(threads, torch)
  tile = args.tile or inference.DEFAULT_TILE
  batch_size = args.batch_size or inference.DEFAULT_BATCH_SIZE
  rows, targets = [], None
  start = time.perf_counter()
  if "matmul" in parts:
    rows += suite.bench_matmul(args.matmul_n, args.repeats, torch)
  if "inference" in parts:
    widths = [int(w) for w in args.widths.split(",")]
    architectures = [a.strip() for a in args.architectures.split(",") if a.strip()]
    configs = suite.inference_configs(widths, args.depth, architectures, parse_dilations(args))
    rows += suite.bench_inference(parse_sizes(args.sizes), configs, tile, batch_size,
                                  args.repeats, args.big_repeats, torch)
  if "unet" in parts:
    unet, reference = unet_configs(args)
    rows += suite.bench_unet(parse_sizes(args.sizes), unet, reference, args.unet_tile or tile,
                             batch_size,
                             args.repeats, args.big_repeats, torch)
    from benchmarks import flops  # pylint: disable=g-import-not-at-top
    from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
    flops_ratio = flops.flops_per_pixel(unet) / flops.flops_per_pixel(reference)
    notes.append(f"{models.describe(unet.to_dict())}: "
                 f"{flops.flops_per_pixel(unet) / 1e3:.1f} kFLOP per pixel "
                 f"forward, {flops_ratio:.3f}x GDCNet w{reference.width} d{reference.depth}'s "
                 f"{flops.gdcnet_flops_per_pixel(reference.width, reference.depth) / 1e3:.1f}; "
                 f"receptive field {2 * unet.radius + 1} px")
  if "train" in parts:
    rows += suite.bench_train([c.strip() for c in args.train_configs.split(",")], args.repeats,
                              torch)
  if "datagen" in parts:
    try:
      rows += suite.bench_datagen(args.datagen_resolution, args.spp, args.repeats)
    except ImportError as e:
      notes.append(f"datagen skipped: {e}")
  loader_rows = []
  if "loader" in parts:
    from benchmarks import loader  # pylint: disable=g-import-not-at-top
    loader_rows = [loader.consumed_row(args.loader_consumed_config)] + loader.bench_loader(
        [int(n) for n in args.loader_images.split(",")], args.loader_resolution,
        args.loader_steps, args.loader_train_steps, args.loader_train_config,
        workdir=args.loader_tmp)
    rows += loader_rows
  limit = report.matmul_limit(rows)
  if limit is None and any("gflops_per_s" in r for r in rows):
    notes.append("no matmul part: fractions of the limit not computed")
  report.add_ratios(rows, limit)
  if "unet" in parts:
    label = f"GDCNet w{reference.width} d{reference.depth}"
    targets = report.unet_targets(rows, flops_ratio, label)
  machine["limit_gflops_per_s"] = limit
  machine["wall_s"] = time.perf_counter() - start
  if hasattr(os, "getloadavg"):
    machine["load_average_end"] = list(os.getloadavg())
  table = report.format_table(rows)
  if loader_rows:
    from benchmarks import loader  # pylint: disable=g-import-not-at-top
    table += "\n\n" + loader.format_loader_table(loader_rows)
  if targets:
    table += "\n\n" + report.format_targets(targets)
  return {"machine": machine, "notes": notes, "results": rows, "table": table,
          "targets": targets}


def main(argv=None) -> int:
  args = parse_args(argv)
  from benchmarks import report  # pylint: disable=g-import-not-at-top

  result = run(args)
  machine = result["machine"]
  print(f"{machine['processor']}, {machine['threads']} threads, jax {machine['jax']} "
        f"({machine['jax_backend']}), torch {machine['torch']}, XLA_FLAGS={machine['xla_flags']!r}")
  print(f"load average at start {machine.get('load_average_start')}, "
        f"at end {machine.get('load_average_end')}; limit "
        f"{machine['limit_gflops_per_s'] or float('nan'):.1f} GFLOP/s")
  print(result["table"])
  for note in result["notes"]:
    print("note:", note)
  if args.out:
    path = report.write_json(args.out, machine, result["results"], result["notes"],
                             result["targets"])
    print(f"wrote {path}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
