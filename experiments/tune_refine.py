"""Tunes the cell refinement weight λ of a model per bit depth, on val images.

The refinement (gdc_jax.restoration.refine.box_refine, after the network in
gdc_jax.restoration.inference.tiled_restore) smooths the network's surface inside the
quantization cell: ĥ = argmin E_thin-plate(h) + (λ/2)‖h − ĥ_net‖², |h − h_g| ≤ ½.
For each bit depth b this restores the val images at b bits once with the
network, refines them with every λ of --grid, and keeps

  λ_b = the λ with the lowest capped mean normal error among those whose
        mean PSNR is at most --psnr_tolerance_db below the network's alone
        and whose capped mean is below it (none: 0, no refinement),

so the refinement costs at most a tenth of a dB of PSNR on val and buys
what it can of the normals. The table goes to <--out>/refine.json (model_folder.REFINE_JSON, read by
model_folder.table_refine_weight for `gdc restore --refine auto`), written to a
temporary name and renamed; every λ's val numbers are in it.

  python -m experiments.tune_refine --checkpoint gdc_jax/weights/default \
      --dataset_dir runs/release/data --parts meshes,heights --bits 2,3,4,5,6,7,8 \
      --out gdc_jax/weights/default

Val only: the test split is never read here.
"""

import math
from pathlib import Path

from absl import app
from absl import flags
import numpy as np

from gdc_jax.restoration import model_folder
from gdc_jax.restoration import refine
from gdc_jax.restoration import checkpoint
from gdc_jax import errors
from gdc_jax.evaluation import testsets
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.restoration import inference
from gdc_jax.core import metrics

_CHECKPOINT = flags.DEFINE_string("checkpoint", None, "Model directory or training workdir.")
_DATASET = flags.DEFINE_string("dataset_dir", None, "A data_gen dataset with a val split.")
_PARTS = flags.DEFINE_list("parts", [], "Parts of a combined dataset to tune on (all: empty).")
_MAX_IMAGES = flags.DEFINE_integer("max_images", 8, "Val images per part (0: all).",
                                   lower_bound=0)
_BITS = flags.DEFINE_list("bits", ["2", "3", "4", "5", "6", "7", "8"], "Bit depths to tune.")
_GRID = flags.DEFINE_list("grid", ["100", "30", "10", "3", "1", "0.3", "0.1", "0.03"],
                          "Weights λ to try (per squared level).")
_TOLERANCE = flags.DEFINE_float("psnr_tolerance_db", 0.1, "PSNR a refinement may cost on val.",
                                lower_bound=0.0)
_ITERATIONS = flags.DEFINE_integer("iterations", 500, "Solver iterations (box_refine).",
                                   lower_bound=1)
_OUT = flags.DEFINE_string("out", None, "Folder to write refine.json into (the model's).")
flags.mark_flags_as_required(["checkpoint", "dataset_dir", "out"])


# Flag values checked as they are parsed (absl validators: one line, exit 1, before main).


def parse_bits(values: list[str]) -> list[int]:
  """--bits as whole numbers in 1..16 (at least one); flags.ValidationError otherwise."""
  try:
    bits = [int(b) for b in values]
  except ValueError:
    bits = []
  if not bits or any(not 1 <= b <= 16 for b in bits):
    raise flags.ValidationError("need one or more whole numbers in 1..16")
  return bits


def parse_grid(values: list[str]) -> list[float]:
  """--grid as finite weights > 0; flags.ValidationError otherwise."""
  try:
    grid = [float(w) for w in values]
  except ValueError:
    grid = [math.nan]
  if any(not (math.isfinite(w) and w > 0) for w in grid):
    raise flags.ValidationError("need finite weights > 0")
  return grid


def _finite(value: float) -> bool:
  if not math.isfinite(value):
    raise flags.ValidationError("need a finite number >= 0")
  return True


flags.register_validator("bits", parse_bits)
flags.register_validator("grid", parse_grid)
flags.register_validator("psnr_tolerance_db", _finite)


def choose(rows: list[dict], tolerance_db: float = 0.1) -> float:
  """λ of the lowest capped mean among rows within tolerance_db of the network's PSNR; 0 if none.

  The network's own row has weight None; a λ must also lower its capped mean.
  """
  network = next(r for r in rows if r["weight"] is None)
  better = [r for r in rows if r["weight"] is not None
            and r["psnr_db"] >= network["psnr_db"] - tolerance_db
            and r["capped_mean_deg"] < network["capped_mean_deg"]]
  return min(better, key=lambda r: r["capped_mean_deg"])["weight"] if better else 0.0


def tune_depth(images, params, config, bits: int, grid, iterations: int) -> list[dict]:
  """Mean val PSNR / capped mean of the network alone (weight None) and of each λ."""
  sums = {None: [], **{w: [] for w in grid}}
  clip = inference.residual_clip(config, bits)
  for image in images:
    image = testsets.degrade(image, bits=bits)
    truth = image.in_gray_levels(image.truth)
    net = inference.tiled_restore(image.gray, params, config, mask=image.mask, bits=bits)
    for weight in sums:
      out = net if weight is None else refine.box_refine(
          net, image.gray, image.mask, weight=weight, iterations=iterations,
          half_width_gray=clip)
      m = metrics.evaluate_pair(image.in_gray_levels(out), truth, image.mask)
      sums[weight].append((m["psnr_db"], m["capped_mean_deg"]))
  return [{"weight": w, "psnr_db": float(np.mean([p for p, _ in v])),
           "capped_mean_deg": float(np.mean([c for _, c in v]))} for w, v in sums.items()]


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  grid, bits_list = parse_grid(_GRID.value), parse_bits(_BITS.value)
  out = Path(_OUT.value) / model_folder.REFINE_JSON
  if out.parent.exists() and not out.parent.is_dir():
    raise errors.ConfigError(f"--out={_OUT.value}: not a folder")
  params, config, _ = checkpoint.read_model(_CHECKPOINT.value)
  images = []
  for part in _PARTS.value or [None]:
    images += datasets.load_split(_DATASET.value, "val", max_images=_MAX_IMAGES.value or None,
                                    part=part)
  table = {"rule": choose.__doc__, "psnr_tolerance_db": _TOLERANCE.value, "checkpoint": str(_CHECKPOINT.value),
           "dataset_dir": str(Path(_DATASET.value).absolute()), "parts": _PARTS.value,
           "val_images": [im.name for im in images], "iterations": _ITERATIONS.value,
           "weights": {}, "val": {}}
  for bits in bits_list:
    rows = tune_depth(images, params, config, bits, grid, _ITERATIONS.value)
    weight = choose(rows, _TOLERANCE.value)
    table["weights"][str(bits)] = weight
    table["val"][str(bits)] = rows
    net = rows[0]
    best = next((r for r in rows if r["weight"] == weight), net)
    print(f"{bits} bits: network {net['psnr_db']:.2f} dB / {net['capped_mean_deg']:.2f}°, "
          f"λ = {weight:g}: {best['psnr_db']:.2f} dB / {best['capped_mean_deg']:.2f}°", flush=True)
  out.parent.mkdir(parents=True, exist_ok=True)
  formats.write_json(out, table)  # atomic, strict JSON (no NaN / Infinity)
  print(f"wrote {out}")


if __name__ == "__main__":
  errors.run(main, "experiments.tune_refine")
