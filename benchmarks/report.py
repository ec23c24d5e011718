"""Ratios against the peer and the limit, the printed table, the JSON file."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

LIMIT_PART = "matmul"


def matmul_limit(rows: list[dict]) -> float | None:
  """The best float32 matmul rate measured (GFLOP/s), or None."""
  rates = [r["gflops_per_s"] for r in rows if r["part"] == LIMIT_PART]
  return max(rates) if rates else None


def add_ratios(rows: list[dict], limit_gflops: float | None = None,
               base: str = "jax", peer: str = "torch") -> list[dict]:
  """Adds 'fraction_of_limit' (GFLOP/s ÷ limit) and, to `base` rows with a
  `peer` row of the same name, 'time_ratio_vs_torch' = base time ÷ peer time
  (< 1: JAX is faster)."""
  peers = {r["name"]: r for r in rows if r["framework"] == peer}
  for row in rows:
    if limit_gflops and "gflops_per_s" in row and row["part"] != LIMIT_PART:
      row["fraction_of_limit"] = row["gflops_per_s"] / limit_gflops
    if row["framework"] == base and row["name"] in peers:
      row["time_ratio_vs_torch"] = row["median_s"] / peers[row["name"]]["median_s"]
  add_architecture_ratios(rows)
  add_reference_ratios(rows)
  return rows


def _same_work(row: dict) -> tuple:
  return (row["framework"], row["width"], row["depth"], tuple(row["size"]), row["tile"])


def add_architecture_ratios(rows: list[dict], reference: str = "gdcnet") -> list[dict]:
  """Adds 'time_ratio_vs_gdcnet' = time ÷ GDCNet's time to inference rows of another
  architecture with a GDCNet row of the same framework, width, depth, size and tile
  (> 1: the other architecture costs more per pixel)."""
  inference = [r for r in rows if r["part"] == "inference" and "architecture" in r]
  gdcnet = {_same_work(r): r for r in inference if r["architecture"] == reference}
  for row in inference:
    if row["architecture"] != reference and _same_work(row) in gdcnet:
      row["time_ratio_vs_gdcnet"] = row["median_s"] / gdcnet[_same_work(row)]["median_s"]
  return rows


def add_reference_ratios(rows: list[dict]) -> list[dict]:
  """Adds 'time_ratio_vs_gdcnet' = time ÷ the time of the row named by the row's 'reference'
  (benchmarks.suite.bench_unet: the GDCNet of the same size), same framework."""
  by_name = {(r["name"], r["framework"]): r for r in rows}
  for row in rows:
    reference = by_name.get((row.get("reference"), row["framework"]))
    if reference is not None:
      row["time_ratio_vs_gdcnet"] = row["median_s"] / reference["median_s"]
  return rows


# Issue 26's speed targets for the UNet (medians after warm-up, the 2-core CPU).
RESTORE_1024_TARGET_S = 1.5   # restore of a 1024² map, the network alone
JAX_VS_TORCH_TARGET = 1.0     # JAX time ÷ the torch peer's, at every size


def unet_targets(rows: list[dict], flops_ratio: float | None = None,
                 reference: str = "GDCNet w32 d8") -> list[dict]:
  """Issue 26's targets against the measured 'unet' rows: [{"target", "value", "limit", "met"}].

  flops_ratio: the UNet's counted forward FLOPs per pixel ÷ the reference's
  (benchmarks.flops.unet_vs_gdcnet), target ≤ 1/4. Rows need add_ratios first.
  """
  from benchmarks import flops  # pylint: disable=g-import-not-at-top

  targets = []
  def add(target, value, limit):
    targets.append({"target": target, "value": value, "limit": limit, "met": value <= limit})

  if flops_ratio is not None:
    add(f"UNet FLOPs per pixel / {reference}'s", flops_ratio, flops.UNET_FLOPS_TARGET)
  unet = [r for r in rows if r["part"] == "unet" and r["architecture"] == "unet"
          and r["framework"] == "jax"]
  for row in unet:
    height, width = row["size"]
    if (height, width) == (1024, 1024):
      add("UNet restore of 1024x1024 (JAX), s", row["median_s"], RESTORE_1024_TARGET_S)
    if "time_ratio_vs_torch" in row:
      add(f"UNet JAX / torch peer, {width}x{height}", row["time_ratio_vs_torch"],
          JAX_VS_TORCH_TARGET)
  return targets


def format_targets(targets: list[dict]) -> str:
  """One line per target: value against the limit, met or missed (by how much)."""
  lines = []
  for t in targets:
    verdict = "met" if t["met"] else f"missed by {t['value'] / t['limit'] - 1:.0%}"
    lines.append(f"target: {t['target']:44} {t['value']:9.3f} <= {t['limit']:<6g} {verdict}")
  return "\n".join(lines)


def _fmt(value, spec: str) -> str:
  if value is None or (isinstance(value, float) and math.isnan(value)):
    return "-"
  return format(value, spec)


def format_table(rows: list[dict]) -> str:
  """One line per result: time (median, spread), FLOPs, GFLOP/s, fraction of limit, ratios
  (to torch, to GDCNet), peak resident memory during the timed calls (GB, where measured)."""
  header = (f"{'name':44} {'fw':13} {'median s':>9} {'spread':>7} {'n':>2} {'GFLOP':>9} "
            f"{'GFLOP/s':>8} {'limit':>6} {'rate':>14} {'jax/torch':>9} {'vs gdcnet':>9} "
            f"{'peak GB':>7}")
  lines = [header, "-" * len(header)]
  for r in rows:
    if "mpx_per_s" in r:
      rate = f"{r['mpx_per_s']:.3f} Mpx/s"
    elif "pixels_per_s" in r:
      rate = f"{r['pixels_per_s'] / 1e3:.1f} kpx/s"
    else:
      rate = ""
    lines.append(
        f"{r['name'][:44]:44} {r['framework'][:13]:13} {r['median_s']:9.4f} "
        f"{r['spread']:7.1%} {r['repeats']:2d} {_fmt(r.get('flops', None) and r['flops'] / 1e9, '9.2f')} "
        f"{_fmt(r.get('gflops_per_s'), '8.1f')} {_fmt(r.get('fraction_of_limit'), '6.0%')} "
        f"{rate:>14} {_fmt(r.get('time_ratio_vs_torch'), '9.2f')} "
        f"{_fmt(r.get('time_ratio_vs_gdcnet'), '9.2f')} "
        f"{_fmt(r.get('peak_rss_bytes') and r['peak_rss_bytes'] / 1e9, '7.2f')}")
  return "\n".join(lines)


def machine_info(threads: int, torch=None) -> dict[str, Any]:
  """Versions, CPU, thread count and load average (the runs are only as quiet as the machine)."""
  import platform  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top

  info = {"platform": platform.platform(), "processor": _cpu_model(), "threads": threads,
          "jax": jax.__version__, "jax_backend": jax.default_backend(),
          "jax_devices": [str(d) for d in jax.devices()], "numpy": np.__version__,
          "torch": getattr(torch, "__version__", None),
          "xla_flags": os.environ.get("XLA_FLAGS", "")}
  if hasattr(os, "getloadavg"):
    info["load_average_start"] = list(os.getloadavg())
  return info


def _cpu_model() -> str:
  try:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
      if line.startswith("model name"):
        return line.split(":", 1)[1].strip()
  except OSError:
    pass
  import platform  # pylint: disable=g-import-not-at-top
  return platform.processor()


def write_json(path: str | Path, machine: dict, rows: list[dict], notes: list[str],
               targets: list[dict] | None = None) -> Path:
  """{"machine", "notes", "results"} (and "targets" where given) as indented JSON (parent
  folders created)."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  data = {"machine": machine, "notes": notes, "results": rows}
  if targets is not None:
    data["targets"] = targets
  path.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")
  return path


def _json_default(value):
  if hasattr(value, "tolist"):
    return value.tolist()
  if hasattr(value, "_asdict"):
    return value._asdict()
  raise TypeError(f"not JSON serializable: {type(value)}")
