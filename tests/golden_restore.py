"""Golden outputs of the three restore paths (CLI, one-call API, page), for refactor checks.

    python tests/golden_restore.py OUTDIR

A plain script (no test_ functions, pytest does not collect it). It makes a
fixed set of small inputs (numpy seed, Pillow), restores each through

  * the CLI:  gdc_jax[.apps].cli.main(["restore", IN, "-o", OUT.exr, "--units", "levels", "-q"])
    (also one 16-bit .png output, and the frames folder of the animated GIF),
  * the API:  gdc_jax.restore(levels, bits=..., jpeg=..., jpeg_table=..., mask=...),
  * the page: gdc_jax[.apps].app.restore_upload(read_upload(IN, bits=...)),

and writes into OUTDIR:

  inputs/   the input files and their source levels (<case>.levels.npy)
  cli/      <case>.exr (+ <case>.exr.npy: the EXR decoded by the project's EXR
            reader), a_relief8.png (+ .png.npy, its uint16 values), e_anim3/
            (frames), <case>.log.txt (exit status and the CLI's gdc: lines)
  api/      <case>.npy (float32 result of gdc_jax.restore; <case>_container: of the
            uint16 container values, step detected; d16_4bit_in16_refine_off: refine="off",
            to show "auto" refines at 4 bits; c_jpeg_q75.jpeg_table.npy: the table passed)
  page/     <case>.npy (float32 result of restore_upload), <case>.describe.md
            (the page's description of the upload), e_anim3.error.txt (the
            page refuses animations)
  sha256.txt  sha256 of every file above (sorted relative paths)
  checks.json plausibility checks (finite; round(restored) == levels for the
            rounding models; the JPEG residual bound), not in sha256.txt
  meta.json   layout, module files and versions; not in sha256.txt

The process pins itself to one CPU before jax loads (XLA's thread count changes
the last bit of the outputs); compare runs on the same CPU kind and versions.

It works with the original layout (gdc_jax.cli, gdc_jax.app, gdc_jax.io,
gdc_jax.jpeg) and with the layered one (gdc_jax.apps.cli, gdc_jax.apps.app,
gdc_jax.files.formats, gdc_jax.core.jpeg): the layout is that of
gdc_jax.apps when it exists. Exit status 1 if a check failed.
To compare two runs: diff OUTDIR1/sha256.txt OUTDIR2/sha256.txt.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")  # no accelerator probing messages
# XLA's CPU thread pool is sized by the CPUs this process may use, and the network's
# convolutions (Eigen, gdc_jax compile_options) then sum in another order: on 1 and on 2 cores
# the outputs differ in the last bit (1 ulp, a few % of pixels). One CPU, before jax loads,
# makes the outputs those of one thread on any machine (same CPU kind and library versions).
AFFINITY_BEFORE = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
if AFFINITY_BEFORE:
  os.sched_setaffinity(0, AFFINITY_BEFORE[:1])

import contextlib
import hashlib
import importlib
import io as std_io
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageSequence

import gdc_jax

# The layout is that of the gdc_jax package imported, judged by its own folder: the editable
# install's finder serves a submodule missing there (gdc_jax.apps under PYTHONPATH=<an original
# worktree>) from the editable checkout, so a bare try/except ImportError would mix two trees.
ROOT = Path(gdc_jax.__file__).resolve().parent
try:
  if not (ROOT / "apps" / "__init__.py").is_file():
    raise ModuleNotFoundError("no gdc_jax.apps in " + str(ROOT), name="gdc_jax.apps")
  from gdc_jax.apps import app as gdc_app  # new layout
  from gdc_jax.apps import cli as gdc_cli
  LAYOUT = "layered"
except ModuleNotFoundError as missing:  # an ImportError; only the absent package means "original"
  if not (missing.name or "").startswith("gdc_jax.apps"):
    raise
  from gdc_jax import app as gdc_app  # original layout
  from gdc_jax import cli as gdc_cli
  LAYOUT = "original"

if LAYOUT == "layered":
  _formats = importlib.import_module("gdc_jax.files.formats")
  gdc_jpeg = importlib.import_module("gdc_jax.core.jpeg")
else:
  _formats = importlib.import_module("gdc_jax.io")
  gdc_jpeg = importlib.import_module("gdc_jax.jpeg")


def foreign_modules() -> list[str]:
  """gdc_jax modules loaded from outside ROOT (a mixed import of two trees)."""
  found = []
  for name, module in sorted(sys.modules.items()):
    file = getattr(module, "__file__", None)
    if ((name == "gdc_jax" or name.startswith("gdc_jax.")) and file
        and not Path(file).resolve().is_relative_to(ROOT)):
      found.append(f"{name} ({file})")
  return found


read_exr = _formats.read_exr

SEED = 20261217
FULL_SCALE = 255.0  # gray levels at full scale (what --units levels and the page write)


# ----------------------------------------------------------------------------
# Inputs


def relief(rng: np.random.Generator, shape: tuple[int, int], bumps: int = 6) -> np.ndarray:
  """A smooth relief in 0..1: a sum of gaussian bumps and a gentle tilt, normalized."""
  rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
  height = 0.3 * rows / shape[0] + 0.2 * cols / shape[1]
  for _ in range(bumps):
    r0, c0 = rng.uniform(0, shape[0]), rng.uniform(0, shape[1])
    sigma = rng.uniform(0.08, 0.3) * min(shape)
    amplitude = rng.uniform(-1.0, 1.0)
    height += amplitude * np.exp(-((rows - r0)**2 + (cols - c0)**2) / (2 * sigma**2))
  height -= height.min()
  return height / height.max()


def quantized(height01: np.ndarray, bits: int) -> np.ndarray:
  top = 2**bits - 1
  return np.round(height01 * top).astype(np.uint8 if bits <= 8 else np.uint16)


def make_inputs(folder: Path) -> dict[str, dict]:
  """Writes the input files; returns per case: file, levels, bits, gray_per_level, ..."""
  rng = np.random.default_rng(SEED)
  folder.mkdir(parents=True)
  cases: dict[str, dict] = {}

  # (a) 8-bit grayscale PNG of a smooth relief, 96x96.
  levels = quantized(relief(rng, (96, 96)), 8)
  Image.fromarray(levels, mode="L").save(folder / "a_relief8.png")
  cases["a_relief8"] = {"file": "a_relief8.png", "levels": levels, "bits": 8, "gray_per_level": 1.0}

  # (b) 10-bit data in a 16-bit PNG as multiples of 64 (detected as 10-bit).
  levels = quantized(relief(rng, (64, 64)), 10)
  container = (levels.astype(np.uint16) * 64).astype(np.uint16)
  Image.fromarray(container).save(folder / "b_10bit_in16.png")
  cases["b_10bit_in16"] = {"file": "b_10bit_in16.png", "levels": levels, "bits": 10,
                               "container": container, "gray_per_level": 64 * FULL_SCALE / 65535}

  # (c) JPEG (Pillow, quality 75) of an 8-bit relief.
  source = quantized(relief(rng, (64, 64)), 8)
  Image.fromarray(source, mode="L").save(folder / "c_jpeg_q75.jpg", quality=75)
  with Image.open(folder / "c_jpeg_q75.jpg") as pil:
    decoded = np.asarray(pil.convert("L")).copy()
  cases["c_jpeg_q75"] = {"file": "c_jpeg_q75.jpg", "levels": decoded, "source": source, "bits": 8,
                             "gray_per_level": 1.0, "jpeg": True}

  # (d) 4-bit data, the same levels in two containers: a 16-bit PNG as multiples of 4096
  # (detected as 4-bit) and an 8-bit PNG as multiples of 16 (read as 4-bit with --bits 4).
  levels = quantized(relief(rng, (64, 64)), 4)
  if np.unique(levels).size != 16:
    raise SystemExit("4-bit relief does not use all 16 levels; the detection would differ")
  container = (levels.astype(np.uint16) * 4096).astype(np.uint16)
  Image.fromarray(container).save(folder / "d16_4bit_in16.png")
  cases["d16_4bit_in16"] = {"file": "d16_4bit_in16.png", "levels": levels, "bits": 4,
                                "container": container, "gray_per_level": 4096 * FULL_SCALE / 65535}
  Image.fromarray((levels * 16).astype(np.uint8), mode="L").save(folder / "d8_4bit_in8.png")
  cases["d8_4bit_in8"] = {"file": "d8_4bit_in8.png", "levels": levels, "bits": 4, "given_bits": 4,
                              "gray_per_level": 16.0}

  # (e) Animated GIF of 3 distinct 8-bit frames.
  frames = np.stack([quantized(relief(rng, (64, 64)), 8) for _ in range(3)])
  pils = [Image.fromarray(f, mode="L") for f in frames]
  pils[0].save(folder / "e_anim3.gif", save_all=True, append_images=pils[1:], duration=100,
               loop=0, optimize=False)
  cases["e_anim3"] = {"file": "e_anim3.gif", "levels": frames, "bits": 8, "gray_per_level": 1.0}

  # (f) 8-bit PNG with an alpha mask (a disk valid, its outside transparent and zero).
  levels = quantized(relief(rng, (64, 64)), 8)
  rows, cols = np.mgrid[0:64, 0:64]
  mask = (rows - 30.5)**2 + (cols - 34.5)**2 < 27.0**2
  levels = np.where(mask, levels, 0).astype(np.uint8)
  alpha = np.where(mask, 255, 0).astype(np.uint8)
  Image.fromarray(np.stack([levels, alpha], -1), mode="LA").save(folder / "f_alpha.png")
  cases["f_alpha"] = {"file": "f_alpha.png", "levels": levels, "mask": mask, "bits": 8,
                          "gray_per_level": 1.0}

  for name, case in cases.items():
    np.save(folder / f"{name}.levels.npy", case["levels"])
    if "mask" in case:
      np.save(folder / f"{name}.mask.npy", case["mask"])
  _check_decoding(folder, cases)
  return cases


def _check_decoding(folder: Path, cases: dict[str, dict]) -> None:
  """The lossless files decode (Pillow) to the levels they were made of."""
  for name, case in cases.items():
    if case.get("jpeg"):
      continue
    with Image.open(folder / case["file"]) as pil:
      frames = [np.asarray(f.convert("L") if pil.format == "GIF" else f.copy())
                for f in ImageSequence.Iterator(pil)]
    stored = np.stack(frames) if len(frames) > 1 else frames[0]
    expected = case.get("container")
    if expected is None:
      expected = case["levels"] * (16 if name == "d8_4bit_in8" else 1)
    if name == "f_alpha":
      stored = stored[..., 0]
    if stored.shape != expected.shape or not np.array_equal(stored.astype(np.int64),
                                                            expected.astype(np.int64)):
      raise SystemExit(f"{case['file']}: does not decode to its levels")


# ----------------------------------------------------------------------------
# The three paths


def run_cli(argv: list[str], log: Path) -> int:
  """gdc main(argv); writes log: rc and the CLI's own 'gdc' lines of stderr."""
  captured = std_io.StringIO()
  with contextlib.redirect_stderr(captured):
    rc = gdc_cli.main(argv)
  lines = [line for line in captured.getvalue().splitlines() if line.startswith("gdc")]
  log.write_text(f"argv: {' '.join(argv)}\nrc: {rc}\n" + "".join(f"{line}\n" for line in lines))
  return rc


def cli_outputs(cases: dict[str, dict]) -> list[str]:
  """Every CLI run (cwd OUTDIR, relative paths); returns problems (unexpected exit status)."""
  problems = []
  runs = []
  for name, case in cases.items():
    src = f"inputs/{case['file']}"
    bits = ["--bits", str(case["given_bits"])] if "given_bits" in case else []
    if name == "e_anim3":
      runs.append((f"{name}", ["restore", src, "-o", f"cli/{name}", "--format", "exr",
                               "--units", "levels", "-q"] + bits, 0))
      # An animation to a single .exr is refused (exit 1) before any work.
      runs.append((f"{name}_to_file", ["restore", src, "-o", f"cli/{name}.exr", "--units",
                                       "levels", "-q"] + bits, 1))
      continue
    runs.append((name, ["restore", src, "-o", f"cli/{name}.exr", "--units", "levels", "-q"]
                 + bits, 0))
    if name == "a_relief8":
      runs.append((f"{name}_png", ["restore", src, "-o", f"cli/{name}.png", "-q"], 0))
  for label, argv, expected in runs:
    rc = run_cli(argv, Path(f"cli/{label}.log.txt"))
    if rc != expected:
      problems.append(f"cli {label}: exit status {rc}, expected {expected}")
  return problems


def api_outputs(cases: dict[str, dict], folder: Path) -> dict[str, np.ndarray]:
  """gdc_jax.restore on the levels of each case (and the containers, as given)."""
  out = {}
  for name, case in cases.items():
    kwargs = {}
    if case["bits"] != 8:
      kwargs["bits"] = case["bits"]
    if case.get("jpeg"):
      kwargs.update(jpeg=True, jpeg_table=gdc_jpeg.read_luma_table(f"inputs/{case['file']}"))
      np.save(folder / f"{name}.jpeg_table.npy", np.asarray(kwargs["jpeg_table"]))
    if "mask" in case:
      kwargs["mask"] = case["mask"]
    if name == "d8_4bit_in8":  # the same levels as d16_4bit_in16 (its API run)
      continue
    out[name] = gdc_jax.restore(case["levels"], **kwargs)
    if "container" in case:  # uint16 container values: the step is detected
      out[f"{name}_container"] = gdc_jax.restore(case["container"])
    if case["bits"] == 4:  # without the cell refinement of refine.json (auto: λ = 3 at 4 bits)
      out[f"{name}_refine_off"] = gdc_jax.restore(case["levels"], refine="off", **kwargs)
  for name, restored in out.items():
    np.save(folder / f"{name}.npy", np.asarray(restored))
  return out


def page_outputs(cases: dict[str, dict], folder: Path) -> dict[str, np.ndarray]:
  """restore_upload(read_upload(file, bits=...)) of each case; a refusal is written as text."""
  out = {}
  for name, case in cases.items():
    try:
      upload = gdc_app.read_upload(f"inputs/{case['file']}", bits=case.get("given_bits"))
    except Exception as e:  # noqa: BLE001  (recorded, e.g. the animation's refusal)
      (folder / f"{name}.error.txt").write_text(f"{type(e).__name__}: {e}\n")
      continue
    (folder / f"{name}.describe.md").write_text(gdc_app.describe(upload) + "\n")
    restored = gdc_app.restore_upload(upload)
    out[name] = restored
    np.save(folder / f"{name}.npy", np.asarray(restored))
  return out


# ----------------------------------------------------------------------------
# Checks and hashes


def _rounding_check(restored, levels, per_level, mask=None) -> dict:
  """finite; round(restored / per_level) == levels (and == levels outside the mask)."""
  restored = np.asarray(restored, np.float64)
  levels = np.asarray(levels, np.float64)
  scaled = restored / per_level
  report = {"shape": list(restored.shape), "finite": bool(np.isfinite(restored).all()),
                "min": float(np.nanmin(restored)), "max": float(np.nanmax(restored)),
                "rounds_to_levels": bool(np.array_equal(np.round(scaled), levels)),
                "max_abs_residual_levels": float(np.max(np.abs(scaled - levels))),
                "changed_pixels": int(np.count_nonzero(scaled != levels))}
  if mask is not None:
    report["unchanged_outside_mask"] = bool(np.array_equal(scaled[..., ~mask], levels[..., ~mask]))
  report["ok"] = report["finite"] and report["rounds_to_levels"] and report.get(
      "unchanged_outside_mask", True) and report["changed_pixels"] > 0
  return report


def _jpeg_check(restored, decoded) -> dict:
  restored = np.asarray(restored, np.float64)
  residual = np.abs(restored - decoded)
  bound = float(gdc_jpeg.JPEG_RESIDUAL_BOUND)
  report = {"shape": list(restored.shape), "finite": bool(np.isfinite(restored).all()),
                "min": float(restored.min()), "max": float(restored.max()),
                "max_abs_residual": float(residual.max()), "residual_bound": bound,
                "changed_pixels": int(np.count_nonzero(residual))}
  report["ok"] = report["finite"] and report["max_abs_residual"] <= bound
  return report


def checks(cases, api, page) -> dict:
  """Per output: finite and plausible; plus the largest differences between the paths."""
  result: dict[str, dict] = {}

  def check(key, restored, case, per_level):
    if case.get("jpeg"):
      result[key] = _jpeg_check(np.asarray(restored) / per_level, case["levels"])
    else:
      result[key] = _rounding_check(restored, case["levels"], per_level, case.get("mask"))

  cli = {}
  for name, case in cases.items():
    if name == "e_anim3":
      files = sorted(Path(f"cli/{name}").glob("*.exr"))
      if len(files) != 3:
        result[f"cli/{name}"] = {"ok": False, "error": f"{len(files)} frame files, expected 3"}
        continue
      cli[name] = np.stack([read_exr(f) for f in files])
    elif Path(f"cli/{name}.exr").is_file():
      cli[name] = read_exr(f"cli/{name}.exr")
    else:
      result[f"cli/{name}.exr"] = {"ok": False, "error": "missing"}
      continue
    check(f"cli/{name}", cli[name], case, case["gray_per_level"])
  png = Path("cli/a_relief8.png")
  if png.is_file():
    with Image.open(png) as pil:
      values = np.asarray(pil).astype(np.float64)
    check("cli/a_relief8.png", values, cases["a_relief8"], 257.0)
  for name, restored in api.items():
    base = name.removesuffix("_container").removesuffix("_refine_off")
    case = cases[base]
    per_level = case["gray_per_level"] * 65535 / FULL_SCALE if name.endswith("_container") else 1.0
    check(f"api/{name}", restored, case, per_level)
  for name, restored in page.items():
    check(f"page/{name}", restored, cases[name], cases[name]["gray_per_level"])

  agree = {}  # the same restoration by two paths, in full-scale gray levels
  for name, case in cases.items():
    api_name = "d16_4bit_in16" if name == "d8_4bit_in8" else name
    if api_name not in api:
      continue
    api_gray = np.asarray(api[api_name], np.float64) * case["gray_per_level"]
    for label, other in (("cli", cli.get(name)), ("page", page.get(name))):
      if other is not None:
        agree[f"{label}/{name} vs api"] = float(np.max(np.abs(np.asarray(other, np.float64)
                                                              - api_gray)))
  for name in [n for n in api if n.endswith("_refine_off")]:  # auto refines at 4 bits
    change = float(np.max(np.abs(np.asarray(api[name.removesuffix("_refine_off")], np.float64)
                                 - np.asarray(api[name], np.float64))))
    result[f"api/{name} vs auto"] = {"max_abs_difference_levels": change, "ok": change > 0}
  return {"outputs": result, "max_abs_difference_between_paths_gray": agree,
              "ok": all(r.get("ok") for r in result.values())}


def write_sha256(outdir: Path) -> None:
  rows = []
  for path in sorted(p for p in outdir.rglob("*") if p.is_file()):
    rel = path.relative_to(outdir).as_posix()
    if rel in ("sha256.txt", "checks.json", "meta.json"):
      continue
    rows.append(f"{hashlib.sha256(path.read_bytes()).hexdigest()}  {rel}\n")
  (outdir / "sha256.txt").write_text("".join(rows))


def decode_exrs(outdir: Path) -> None:
  """<file>.exr.npy beside each EXR (the project's EXR reader), <file>.png.npy beside PNG outputs."""
  for path in sorted(outdir.glob("cli/**/*.exr")):
    np.save(path.with_name(path.name + ".npy"), read_exr(path))
  for path in sorted(outdir.glob("cli/**/*.png")):
    with Image.open(path) as pil:
      np.save(path.with_name(path.name + ".npy"), np.asarray(pil))


def main(argv: list[str]) -> int:
  if len(argv) != 1:
    print(__doc__.split("\n\n")[1], file=sys.stderr)
    return 2
  outdir = Path(argv[0]).resolve()
  if foreign_modules():
    print(f"mixed gdc_jax trees: {', '.join(foreign_modules())}", file=sys.stderr)
    return 2
  if outdir.exists() and any(outdir.iterdir()):
    print(f"{outdir}: exists and is not empty; give a new folder", file=sys.stderr)
    return 2
  outdir.mkdir(parents=True, exist_ok=True)
  os.chdir(outdir)  # every path below is relative, so messages do not name OUTDIR
  import jax
  jax.devices()

  cases = make_inputs(Path("inputs"))
  for sub in ("cli", "api", "page"):
    Path(sub).mkdir()
  problems = cli_outputs(cases)
  api = api_outputs(cases, Path("api"))
  page = page_outputs(cases, Path("page"))
  decode_exrs(Path("."))
  report = checks(cases, api, page)
  report["cli_problems"] = problems
  report["ok"] = report["ok"] and not problems
  Path("checks.json").write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
  meta = {"layout": LAYOUT, "gdc_jax": gdc_jax.__file__, "gdc_jax_modules": sorted(
                  f"{n}: {getattr(m, '__file__', None)}" for n, m in sys.modules.items()
                  if n == "gdc_jax" or n.startswith("gdc_jax.")), "cli": gdc_cli.__file__, "app": gdc_app.__file__,
              "exr_reader": _formats.__file__, "jpeg": gdc_jpeg.__file__, "python": sys.version,
              "numpy": np.__version__, "jax": jax.__version__, "pillow": Image.__version__,
              "cpu_count": os.cpu_count(), "affinity_before": AFFINITY_BEFORE,
              "affinity": sorted(os.sched_getaffinity(0)) if AFFINITY_BEFORE else None,
              "xla_flags": os.environ.get("XLA_FLAGS"), "seed": SEED}
  Path("meta.json").write_text(json.dumps(meta, indent=1) + "\n")
  write_sha256(Path("."))
  foreign = foreign_modules()  # the lazy imports of the runs, too
  bad = [f"module from another tree: {m}" for m in foreign] + [k for k, r in report["outputs"].items() if not r.get("ok")] + problems
  print(f"golden_restore ({LAYOUT} layout): {len(report['outputs'])} outputs checked in {outdir}; "
        + ("all plausible" if not bad else f"FAILED: {', '.join(bad)}"))
  return 0 if not bad else 1


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
