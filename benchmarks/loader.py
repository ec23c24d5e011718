"""The training loader at scale: host memory and patches/s, packed form against EXR/PNG.

Part 'loader' of ``python -m benchmarks.run`` (``--parts loader``). Datasets
of synthetic fBm height maps (:func:`fbm_relief`: relief where a second fBm
field is positive, background 0) of ``--loader_images`` sizes at
``--loader_resolution``:
  * the smallest size is written as EXR/PNG (the human-readable form) and
    read by the EXR loader twice: ``image_cache`` 0 (the default: every
    decoded image kept) and a bounded cache; then packed with
    ``data_gen.pack``'s function (its time is a row) and read again;
  * every other size is written directly in the packed form (no EXR).
Each measurement runs in a fresh process (``python -m benchmarks.loader
DIR ...``) so its resident memory is its own: ``gdc_jax.training.data.train_batches``
with the fields of experiments/configs/default.py (batch, patch,
data_threads, data_prefetch), all of whose batches are consumed, either
as fast as the loader gives them (patches/s) or by the jitted train step of
``--loader_train_config`` (host RSS of training). Peak RSS is sampled every
20 ms (benchmarks.timing.PeakRss); 'rss late' is the RSS over the last
quarter of the batches, which is flat when memory is bounded.

The patches/s the default train step consumes (batch / step time, the
jitted step of experiments/configs/default.py on this machine) is the
'consumed' row (benchmarks.suite.bench_train).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.timing import PeakRss, Timing, rss_bytes


def fbm_field(rng: np.random.Generator, side: int, beta: float = 2.0) -> np.ndarray:
  """Spectral fBm: white noise shaped by |k|^(−β/2), float32 [side, side], zero mean, unit std."""
  ky = np.fft.fftfreq(side)[:, None]
  kx = np.fft.rfftfreq(side)[None, :]
  k = np.sqrt(kx**2 + ky**2)
  k[0, 0] = 1.0
  spectrum = (rng.standard_normal(k.shape) + 1j * rng.standard_normal(k.shape)) * k ** (-beta / 2)
  spectrum[0, 0] = 0.0
  field = np.fft.irfft2(spectrum, s=(side, side))
  return (field / field.std()).astype(np.float32)


def fbm_relief(seed: int, side: int) -> tuple[np.ndarray, np.ndarray]:
  """(height float32 [side, side] gray levels in [20, 220] on the relief, 0 elsewhere; mask bool)."""
  rng = np.random.default_rng(seed)
  height = np.clip(120.0 + 30.0 * fbm_field(rng, side), 20.0, 220.0)
  mask = fbm_field(rng, side, beta=3.0) > -0.3
  return np.where(mask, height, 0.0).astype(np.float32), mask


def _manifest(ids, resolution: int) -> dict:
  samples = [{"id": sid, "scene": i, "view": 0, "split": "train",
              "height": f"samples/{sid}/height.exr", "gray": f"samples/{sid}/gray.png",
              "mask": f"samples/{sid}/mask.png", "record": f"samples/{sid}/record.json"}
             for i, sid in enumerate(ids)]
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top
  return {"format": datasets.MANIFEST_FORMAT, "resolution": resolution, "samples": samples}


def write_synthetic(root: Path, images: int, resolution: int, form: str) -> Path:
  """A dataset of `images` fBm reliefs in `form` 'packed' (packed/ only) or 'exr' (EXR/PNG tree)."""
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top
  from gdc_jax.files import formats  # pylint: disable=g-import-not-at-top
  from gdc_jax.training import patch_store  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import quantize  # pylint: disable=g-import-not-at-top

  root.mkdir(parents=True, exist_ok=True)
  ids = [f"f{i:06d}" for i in range(images)]
  manifest = _manifest(ids, resolution)
  formats.write_json(root / datasets.MANIFEST, manifest)
  if form == "packed":
    patch_store.write_packed(root, ((sid, *fbm_relief(i, resolution)) for i, sid in enumerate(ids)))
    return root
  for i, entry in enumerate(manifest["samples"]):
    (root / "samples" / entry["id"]).mkdir(parents=True, exist_ok=True)
    height, mask = fbm_relief(i, resolution)
    formats.write_exr(root / entry["height"], height)
    formats.write_png(root / entry["gray"], quantize.to_uint(height))
    formats.write_png(root / entry["mask"], (mask * 255).astype(np.uint8))
  return root


def probe(dataset_dir: str, steps: int, image_cache: int, train_config: str | None) -> dict:
  """One measurement, in this process: `steps` batches of the default config's loader."""
  from experiments.configs import default  # pylint: disable=g-import-not-at-top
  from gdc_jax.files import datasets  # pylint: disable=g-import-not-at-top
  from gdc_jax.training import data  # pylint: disable=g-import-not-at-top

  config = default.get_config()
  config.dataset_dir, config.image_cache, config.steps = dataset_dir, image_cache, steps
  consume = (lambda batch: None) if train_config is None else _train_step(config, train_config)
  start_rss = rss_bytes()
  manifest = datasets.load_manifest(dataset_dir, check_files=False)
  late = []
  with PeakRss() as peak:
    batches = data.train_batches(manifest, config)
    consume(next(batches))  # the first batch waits for the threads to start (and compiles)
    start = last = time.perf_counter()
    seconds = []
    for n, batch in enumerate(batches, start=1):
      consume(batch)
      now = time.perf_counter()
      seconds.append(now - last)
      last = now
      if n >= 3 * (steps - 1) // 4:
        late.append(rss_bytes())
    wall = last - start
  seconds = np.asarray(seconds)
  return {"patches_per_s": (steps - 1) * config.batch / wall, "batch": config.batch,
          "patch": config.patch, "steps": steps, "wall_s": wall,
          "median_s": float(np.median(seconds)), "min_s": float(seconds.min()),
          "max_s": float(seconds.max()), "start_rss_bytes": start_rss,
          "peak_rss_bytes": peak.peak_bytes, "late_rss_bytes": [min(late), max(late)],
          "source": type(data.open_source(manifest, manifest.split("train"))).__name__}


def _train_step(config, name: str):
  """Each batch through the jitted train step of experiments/configs/<name>.py (default's batch and patch)."""
  import importlib  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  from jax.sharding import NamedSharding, PartitionSpec as P  # pylint: disable=g-import-not-at-top
  from gdc_jax.core import models  # pylint: disable=g-import-not-at-top
  from gdc_jax.training import train  # pylint: disable=g-import-not-at-top

  model_config = importlib.import_module(f"experiments.configs.{name}").get_config()
  for field in ("width", "depth", "architecture", "dilations"):
    config[field] = model_config[field]
  model = models.make_model(config)
  optimizer = train.make_optimizer(config)
  mesh = train.make_mesh()
  step = train.jit_train_step(config, model, optimizer, mesh)
  sharding = NamedSharding(mesh, P(train.DATA_AXIS))
  holder = {"state": train.init_train_state(config, model, optimizer, mesh)}

  def consume(batch):
    holder["state"], metrics = step(holder["state"], train.shard_local_batch(batch, sharding))
    jax.block_until_ready(metrics)

  return consume


def _run_probe(dataset_dir: Path, steps: int, image_cache: int = 0,
               train_config: str | None = None) -> dict:
  cmd = [sys.executable, "-m", "benchmarks.loader", str(dataset_dir), str(steps), str(image_cache),
         train_config or ""]
  proc = subprocess.run(cmd, capture_output=True, text=True, check=False,
                        env={**os.environ, "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu")})
  if proc.returncode:
    raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr[-2000:]}")
  return json.loads(proc.stdout.strip().splitlines()[-1])


def _row(name: str, images: int, form: str, result: dict, **extra) -> dict:
  timing = Timing(result["median_s"], result["min_s"], result["max_s"], result["steps"] - 1, 1)
  return {"part": "loader", "name": name, "framework": form, **timing.to_dict(), "images": images,
          "pixels_per_s": result["patches_per_s"] * result["patch"] ** 2, **result, **extra}


def bench_loader(image_counts, resolution: int, steps: int, train_steps: int,
                 train_config: str = "tiny", bounded_cache: int = 16,
                 workdir: str | None = None) -> list[dict]:
  """Rows of loader throughput and memory (module docstring); datasets in a temporary folder."""
  from gdc_jax.training import patch_store  # pylint: disable=g-import-not-at-top

  rows = []
  with tempfile.TemporaryDirectory(prefix="gdc_loader_", dir=workdir) as tmp:
    smallest = min(image_counts)
    for images in sorted(image_counts):
      root = Path(tmp) / f"n{images}"
      start = time.perf_counter()
      if images == smallest:
        write_synthetic(root, images, resolution, "exr")
        for cache in (0, bounded_cache):
          rows.append(_row(f"exr {images}x{resolution}² cache {cache or 'all'}", images, "exr",
                           _run_probe(root, steps, cache)))
        rows.append(_row(f"exr {images}x{resolution}² cache {bounded_cache} +train", images, "exr",
                         _run_probe(root, train_steps, bounded_cache, train_config),
                         train_config=train_config))
        rows.append(_row(f"exr {images}x{resolution}² cache all +train", images, "exr",
                         _run_probe(root, train_steps, 0, train_config),
                         train_config=train_config))
        start = time.perf_counter()
        patch_store.pack_dataset(root)
        pack_s = time.perf_counter() - start
      else:
        write_synthetic(root, images, resolution, "packed")
        pack_s = time.perf_counter() - start
      disk = sum(p.stat().st_size for p in (root / patch_store.PACKED_DIR).iterdir())
      common = dict(pack_s=pack_s, packed_bytes=disk)
      rows.append(_row(f"packed {images}x{resolution}²", images, "packed",
                       _run_probe(root, steps), **common))
      rows.append(_row(f"packed {images}x{resolution}² +train", images, "packed",
                       _run_probe(root, train_steps, 0, train_config), train_config=train_config,
                       **common))
      if images != smallest:
        import shutil  # pylint: disable=g-import-not-at-top
        shutil.rmtree(root)
  return rows


def consumed_row(config_name: str = "default", repeats: int = 1) -> dict:
  """Patches/s the jitted train step of `config_name` consumes (batch / median step time)."""
  from benchmarks import suite  # pylint: disable=g-import-not-at-top

  row = suite.bench_train([config_name], repeats)[0]
  row = dict(row, part="loader", name=f"consumed by {row['name']}")
  row["patches_per_s"] = row["batch"] / row["median_s"]
  return row


def format_loader_table(rows: list[dict]) -> str:
  """patches/s, peak and late RSS (GB) of the loader rows, and the ratio to what training consumes."""
  consumed = [r["patches_per_s"] for r in rows if r["name"].startswith("consumed")]
  header = (f"{'loader':44} {'patches/s':>10} {'x consumed':>10} {'peak GB':>8} "
            f"{'late GB':>13} {'pack s':>7} {'disk GB':>7}")
  lines = [header, "-" * len(header)]
  for r in rows:
    late = r.get("late_rss_bytes")
    late_text = f"{late[0] / 1e9:.2f}-{late[1] / 1e9:.2f}" if late else ""
    ratio = (f"{r['patches_per_s'] / consumed[0]:.1f}"
             if consumed and "images" in r and "train_config" not in r else "")
    peak = r.get("peak_rss_bytes")
    lines.append(f"{r['name'][:44]:44} {r['patches_per_s']:10.1f} {ratio:>10} "
                 f"{(peak or 0) / 1e9:8.2f} {late_text:>13} "
                 f"{r['pack_s'] if 'pack_s' in r else float('nan'):7.1f} "
                 f"{r.get('packed_bytes', 0) / 1e9:7.2f}")
  return "\n".join(lines)


if __name__ == "__main__":
  _dir, _steps, _cache, _train = sys.argv[1:5]
  print(json.dumps(probe(_dir, int(_steps), int(_cache), _train or None)))
