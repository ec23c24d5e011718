r"""Datasets of procedural height maps (terrain and relief textures), no render.

  python -m data_gen.height_dataset --out DIR --num_maps N --resolution R \
      [--test_maps T] [--families fbm,ridged,...] [--seed S] [--workers W]

The folder has exactly the layout of a rendered dataset (data_gen/dataset.py):
config.json, manifest.json and samples/sNNNNN_v00/{height.exr, gray.png,
mask.png, record.json}, so gdc_jax.files.datasets.load_manifest reads it and
dataset.combine_datasets merges it with rendered parts.

Map k (k = 0..N+T−1) is the only view (v00) of "scene" k:
  family  families[k mod F];
  params  drawn from the family by Generator(SeedSequence([seed, k]));
  truth   h_o = lo + span · (h − min h)/(max h − min h), float32 gray levels,
          span ~ U[span_min, span_max], lo ~ U[0, 255 − span], so that the
          8-bit rounding h_g = round(h_o) is the only degradation;
  mask    all 255 (every pixel is relief);
  split   dataset.split_of(k, N): k < N train, or val when k mod 5 = 4 (or k
          is the last of 2 ≤ N < 5 maps); k ≥ N test.
record.json holds the family, its parameters, the fit (lo, span) and slope
statistics. Resumable and atomic as dataset.py: every file goes through
gdc_jax.files.atomic's temp + rename, record.json last; a rerun skips finished maps.
The same config gives byte-identical files.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
from pathlib import Path
from typing import Any, Callable

import numpy as np

from data_gen import dataset
from data_gen import scene as scene_lib
from data_gen import terrain
from data_gen import textures
from gdc_jax import errors
from gdc_jax.files import formats
from gdc_jax.core import quantize

FAMILIES = {**terrain.FAMILIES, **textures.FAMILIES}
DEFAULT_FAMILIES = tuple(FAMILIES)  # fbm, ridged, eroded, stamps, panels, rivets, stone, wood


@dataclasses.dataclass(frozen=True)
class HeightConfig:
  """Everything that determines the maps (sharding and workers do not).

  Attributes:
    preset: a name recorded in the manifest (as dataset.GenConfig's).
    families: names from FAMILIES, cycled over the map index.
    num_maps: train + val maps.
    test_maps: extra maps of split 'test' (same families, other seeds).
    resolution: square map side, pixels.
    seed: global seed; map k uses SeedSequence([seed, k]).
    span_min, span_max: range of the gray-level span a map is fitted to.
  """
  preset: str = "heights"
  families: tuple[str, ...] = DEFAULT_FAMILIES
  num_maps: int = 64
  test_maps: int = 8
  resolution: int = 256
  seed: int = 0
  span_min: float = 40.0
  span_max: float = quantize.MAX_LEVEL_8BIT

  def __post_init__(self):
    unknown = [f for f in self.families if f not in FAMILIES]
    if unknown or not self.families:
      raise errors.ConfigError(f"unknown height-map families {unknown or '(none given)'}; "
                       f"known: {sorted(FAMILIES)}")
    if not 0.0 < self.span_min <= self.span_max <= quantize.MAX_LEVEL_8BIT:
      raise errors.ConfigError(f"span_min, span_max = {self.span_min}, {self.span_max}: need "
                       f"0 < span_min <= span_max <= {quantize.MAX_LEVEL_8BIT}")
    if self.resolution < 2 or self.num_maps < 0 or self.test_maps < 0:
      raise errors.ConfigError(f"resolution {self.resolution}, num_maps {self.num_maps}, test_maps "
                       f"{self.test_maps}: need resolution >= 2 and counts >= 0")

  def to_dict(self) -> dict[str, Any]:
    """JSON form (tuples as lists, so it equals what config.json reads back)."""
    return json.loads(json.dumps(dataclasses.asdict(self)))


def family_of(config: HeightConfig, index: int) -> str:
  """The family of map `index`: config.families in turn."""
  return config.families[index % len(config.families)]


def fit_gray_range(raw: np.ndarray, lo: float, span: float) -> np.ndarray:
  """h_o = lo + span · (h − min h)/(max h − min h), float32, clipped to [0, 255]."""
  return np.clip(np.float32(lo) + np.float32(span) * terrain.normalize01(raw), 0.0,
                 quantize.MAX_LEVEL_8BIT)


def slope_stats(height_gray: np.ndarray) -> dict[str, float]:
  """Percentiles 10/50/90/99 of |∇h| (gray levels per pixel, central differences)."""
  gy, gx = np.gradient(np.asarray(height_gray, np.float64))
  p10, p50, p90, p99 = np.percentile(np.hypot(gx, gy), [10, 50, 90, 99])
  return {"slope_p10": float(p10), "slope_p50": float(p50), "slope_p90": float(p90),
          "slope_p99": float(p99)}


def make_map(config: HeightConfig, index: int) -> tuple[np.ndarray, dict[str, Any]]:
  """Map `index`: (h_o float32 [R, R] gray levels, {"family", "params", "fit"})."""
  rng = scene_lib.scene_rng(config.seed, index)
  family = family_of(config, index)
  sample, build = FAMILIES[family]
  params = sample(rng, config.resolution)
  span = float(rng.uniform(config.span_min, config.span_max))
  lo = float(rng.uniform(0.0, quantize.MAX_LEVEL_8BIT - span))
  raw = np.asarray(build(params, config.resolution), np.float32)
  if raw.shape != (config.resolution,) * 2 or not np.all(np.isfinite(raw)):
    raise ValueError(f"height family {family!r} (map {index}, params {params}) gave shape "
                     f"{raw.shape} or non-finite values")
  if not float(raw.max()) > float(raw.min()):
    raise ValueError(f"height family {family!r} (map {index}, params {params}) gave a flat map")
  return fit_gray_range(raw, lo, span), {"family": family, "params": params,
                                         "fit": {"lo": lo, "span": span}}


def split_of(config: HeightConfig, index: int) -> str:
  """The split of map `index`: the scene rule of data_gen.dataset.split_of over num_maps."""
  return dataset.split_of(index, config.num_maps)


def write_map(out: Path, config: HeightConfig, index: int) -> bool:
  """Writes map `index` unless finished; True if it wrote it. record.json last."""
  out = Path(out)
  sid = dataset.sample_id(index, 0)
  if dataset.is_finished(out, sid):
    return False
  files = dataset.sample_files(sid)
  folder = out / "samples" / sid
  folder.mkdir(parents=True, exist_ok=True)
  dataset.remove_leftovers(folder)
  height, spec = make_map(config, index)
  formats.write_exr(out / files["height"], height)
  formats.write_png(out / files["gray"], quantize.to_uint(height))
  formats.write_png(out / files["mask"], np.full(height.shape, 255, np.uint8))
  record = {
      "format": dataset.FORMAT, "id": sid, "scene": index, "view": 0,
      "split": split_of(config, index), "seed": config.seed, "map_seed": [config.seed, index],
      "source": {"kind": "height_family", "resolution": config.resolution}, **spec,
      "stats": {"coverage": 1.0, "min": float(height.min()), "max": float(height.max()),
                **slope_stats(height)},
      "files": {k: Path(v).name for k, v in files.items() if k != "record"},
  }
  formats.write_json(out / files["record"], record)  # last: the "finished" marker.
  return True


def shard_maps(config: HeightConfig, shard_index: int = 0, num_shards: int = 1) -> list[int]:
  """The maps of shard `shard_index` of `num_shards`, test maps included (dataset.shard_indices)."""
  return dataset.shard_indices(config.num_maps + config.test_maps, shard_index, num_shards)


def _worker_map(out: str, config: HeightConfig, index: int) -> bool:
  return write_map(Path(out), config, index)


def generate_height_dataset(config: HeightConfig, out: str | Path, shard_index: int = 0,
                            num_shards: int = 1, workers: int = 1, progress: bool = True,
                            on_sample: Callable[[str], None] | None = None) -> dict[str, Any]:
  """Makes (or completes) this shard's maps and rebuilds the manifest.

  Args:
    config: what to generate.
    out: dataset root (created); config.json must match `config` if present.
    shard_index, num_shards: this run handles maps k with k % num_shards == shard_index.
    workers: processes (spawned); 1 runs in-process.
    progress: show a tqdm bar.
    on_sample: called with each finished sample id (in-process runs; tests use it
      to interrupt a run).

  Returns:
    {"manifest", "generated": new maps, "skipped": already finished}.
  """
  import tqdm  # pylint: disable=g-import-not-at-top

  out = Path(out)
  indices = shard_maps(config, shard_index, num_shards)  # checked before anything is written
  # One run per folder, or per shard of a sharded run (the shards share the folder by design).
  with dataset.run_lock(out, shard_index, num_shards):
    dataset.start_run(out, config)
    pending = [k for k in indices if not dataset.is_finished(out, dataset.sample_id(k, 0))]
    stats = {"generated": 0, "skipped": len(indices) - len(pending)}
    bar = tqdm.tqdm(total=len(indices), initial=stats["skipped"], unit="map", disable=not progress,
                    desc=f"shard {shard_index}/{num_shards}")
    try:
      if workers <= 1:
        for k in pending:
          stats["generated"] += write_map(out, config, k)
          bar.update(1)
          if on_sample is not None:
            on_sample(dataset.sample_id(k, 0))
      else:
        with dataset.worker_pool(workers) as pool:
          futures = [pool.submit(_worker_map, str(out), config, k) for k in pending]
          for future in concurrent.futures.as_completed(futures):
            stats["generated"] += future.result()
            bar.update(1)
    finally:
      bar.close()
    return dict(stats, manifest=dataset.finish_run(out, config, shard_index, num_shards,
                                                 [dataset.sample_id(k, 0) for k in indices]))


def write_height_dataset(out: str | Path, families: tuple[str, ...] = DEFAULT_FAMILIES,
                         num_maps: int = 64, resolution: int = 256, seed: int = 0,
                         test_maps: int = 8, **kwargs) -> dict[str, Any]:
  """generate_height_dataset(HeightConfig(families, num_maps, test_maps, resolution, seed), out, **kwargs)."""
  config = HeightConfig(families=tuple(families), num_maps=num_maps, test_maps=test_maps,
                        resolution=resolution, seed=seed)
  return generate_height_dataset(config, out, **kwargs)


def main(argv):
  """python -m data_gen.height_dataset: generates the dataset of the flags (module docstring)."""
  del argv
  from absl import flags  # pylint: disable=g-import-not-at-top

  f = flags.FLAGS
  config = HeightConfig(families=tuple(f.families), num_maps=f.num_maps, test_maps=f.test_maps,
                        resolution=f.resolution, seed=f.seed, span_min=f.span_min,
                        span_max=f.span_max)
  result = generate_height_dataset(config, f.out, shard_index=f.shard_index, num_shards=f.num_shards,
                                   workers=f.workers)
  print(f"{f.out}: {len(result['manifest']['samples'])} maps in the manifest "
        f"({result['generated']} new, {result['skipped']} already finished)")


def _define_flags():
  from absl import flags  # pylint: disable=g-import-not-at-top

  defaults = HeightConfig()
  flags.DEFINE_string("out", None, "Dataset folder (created).", required=True)
  flags.DEFINE_integer("num_maps", defaults.num_maps, "Train + val maps.")
  flags.DEFINE_integer("test_maps", defaults.test_maps, "Maps of split 'test'.")
  flags.DEFINE_integer("resolution", defaults.resolution, "Map side in pixels.")
  flags.DEFINE_list("families", list(defaults.families), f"Families, from {sorted(FAMILIES)}.")
  flags.DEFINE_integer("seed", defaults.seed, "Global seed.")
  flags.DEFINE_float("span_min", defaults.span_min, "Smallest gray-level span of a map.")
  flags.DEFINE_float("span_max", defaults.span_max, "Largest gray-level span of a map.")
  flags.DEFINE_integer("shard_index", 0, "This shard: maps with k % num_shards == index.")
  flags.DEFINE_integer("num_shards", 1, "Number of shards.")
  flags.DEFINE_integer("workers", 1, "Processes.")


if __name__ == "__main__":
  _define_flags()
  errors.run(main, "data_gen.height_dataset")
