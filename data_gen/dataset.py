"""The dataset on disk: scenes → normal images → bas-reliefs → files and a manifest.

Layout of `<out>/`:

  config.json                      the generation config (a rerun must match it)
  manifest.json                    {"format": "gdc_jax.dataset/1", "resolution", "presets",
                                    "samples": [{"id", "scene", "view", "split", "height",
                                                 "gray", "mask", "record"}, ...]}
  samples/s00000_v00/height.exr    float32 [H, W], channel Y, gray levels [0, 255], background 0
                     gray.png      uint8 = gdc_jax.core.quantize.to_uint(height)
                     mask.png      uint8 0/255 (255 = relief pixel)
                     record.json   seed, objects, camera, compressor parameters, stats

Splits are by scene: scenes 0..N−1 are train, except every fifth (s % 5 == 4)
which is val (80/20), and with 2 ≤ N < 5 scenes the last one is val (so
there is always a val scene); scenes N..N+T−1 (`test_scenes`) are test and
use only held-out meshes.

Resuming: every file is written under a temporary name and renamed
(gdc_jax.files.atomic), and record.json is written last, so a sample is finished iff
its record exists (and names the files, which exist). A rerun skips finished
samples, removes temporary leftovers of its own scenes and redoes the rest.
The manifest is rebuilt atomically from the finished records at the end of
every unsharded run, sorted by id, with no timestamps: it depends only on
what is on disk.

Sharding: shard k of n (n > 1) handles the scenes with s % n == k and, once
all of them are finished, writes only its manifest part

  manifest.parts/shard-0000k-of-0000n.json  {"format": PART_FORMAT, "shard_index", "num_shards",
                                             "expected", "resolution", "presets", "samples"}

never manifest.json (a shard that finished first would list part of the
data). merge_manifest_parts (python -m data_gen.make_dataset --merge DIR)
then checks that every shard 0..n−1 has a part, that the parts agree with
each other and with config.json, and that every sample they list is
finished, and writes manifest.json from the records: byte-identical to the
manifest of one unsharded run. A missing or unfinished shard is an error
naming it and the command that completes it.

One run at a time (:func:`run_lock`, gdc_jax.files.locks): an unsharded run
holds <out>/.gdc_jax.lock, shard k of n its own .gdc_jax.shard-0000k-of-0000n.lock
(the shards of one run write into <out> together); a second run of the same
folder or shard is refused on one line naming the first's pid and command,
before it writes anything.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import dataclasses
import multiprocessing
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from data_gen import basrelief
from data_gen import render as render_lib
from data_gen import scene as scene_lib
from data_gen import shapes as shapes_lib
from gdc_jax import errors
from gdc_jax.files import atomic
from gdc_jax.files import locks
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.core import quantize

FORMAT = datasets.MANIFEST_FORMAT
PART_FORMAT = "gdc_jax.dataset-part/1"
PARTS_DIR = "manifest.parts"
_PART_NAME = re.compile(r"shard-(\d{5})-of-(\d{5})\.json")
# Where --shard_index comes from when not given (and --num_shards > 1): a SLURM
# array task, a Kubernetes indexed job.
SHARD_INDEX_ENV = ("SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX")
VAL_EVERY = 5  # scene s is val when s % 5 == 4: an 80/20 split by scene.
MIN_RESOLUTION = 16  # smaller images hold no patch or validation crop worth the name
# Temporary files in the dataset root older than this are leftovers of a kill.
ROOT_LEFTOVER_AGE_S = 600.0

PRESETS: dict[str, dict[str, Any]] = {
    # A small dataset in a few minutes on a 2-core CPU.
    "defaults": {"num_scenes": 40, "views": 2, "resolution": 256, "spp": 16, "test_scenes": 5},
    # The paper's scale: 1000 scenes × 10 views at 1024² (about 10,000 pairs,
    # 8,000 train / 2,000 val) plus 40 held-out test maps; meant to be run
    # as shards (--num_shards, --shard_index).
    "paper": {"num_scenes": 1000, "views": 10, "resolution": 1024, "spp": 16, "test_scenes": 4},
}


@dataclasses.dataclass(frozen=True)
class GenConfig:
  """Everything that determines the samples (the sharding does not).

  Attributes (grouped: the scenes, their shapes, the images, the seed; the
  order does not matter, to_dict is written with sorted keys):
    preset: name of the preset the values came from (recorded only).
    num_scenes: train + val scenes.
    views: viewpoints per scene.
    test_scenes: extra scenes of held-out meshes (split 'test').
    mesh_dir: folder of meshes, or None for the procedural families.
    skip_bad_meshes: replace unreadable meshes (with a warning) instead of failing.
    mesh_resolution: tessellation of the procedural shapes.
    resolution: square image side, pixels.
    spp: samples per pixel (rounded up to a square).
    relief: the compressor parameters.
    seed: global seed; scene s uses SeedSequence([seed, s]).
  """
  preset: str = "defaults"
  num_scenes: int = 40
  views: int = 2
  test_scenes: int = 5
  mesh_dir: str | None = None
  skip_bad_meshes: bool = False
  mesh_resolution: int = 48
  resolution: int = 256
  spp: int = 16
  relief: basrelief.ReliefParams = basrelief.ReliefParams()
  seed: int = 0

  def __post_init__(self):
    for field, low in (("num_scenes", 1), ("views", 1), ("test_scenes", 0), ("spp", 1),
                       ("resolution", MIN_RESOLUTION), ("mesh_resolution", 4)):
      value = getattr(self, field)
      if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise errors.ConfigError(f"{field} = {value!r}: need a whole number >= {low}")
    if not isinstance(self.relief, basrelief.ReliefParams):
      raise errors.ConfigError(f"relief = {self.relief!r}: need a basrelief.ReliefParams")

  def to_dict(self) -> dict[str, Any]:
    """The config as a plain dict (JSON-ready: <out>/config.json)."""
    return dataclasses.asdict(self)

  @classmethod
  def from_preset(cls, name: str, **overrides) -> "GenConfig":
    """The config of preset `name` with the overrides that are not None (mesh_dir made absolute).

    Raises:
      ValueError: an unknown preset (the message lists the known ones).
    """
    if name not in PRESETS:
      raise ValueError(f"unknown preset {name!r}; use one of {sorted(PRESETS)}")
    values = dict(PRESETS[name], preset=name)
    values.update({k: v for k, v in overrides.items() if v is not None})
    if values.get("mesh_dir"):
      values["mesh_dir"] = str(Path(values["mesh_dir"]).resolve())
    return cls(**values)


def sample_id(scene: int, view: int) -> str:
  """The id and folder name of a sample: 's00012_v03' for scene 12, view 3."""
  return f"s{scene:05d}_v{view:02d}"


def split_of(scene: int, num_scenes: int) -> str:
  """'test' for s ≥ N; else 'val' when s % 5 == 4, or s is the last of 2 ≤ N < 5 scenes; else 'train'."""
  if scene >= num_scenes:
    return "test"
  if 2 <= num_scenes < VAL_EVERY:
    return "val" if scene == num_scenes - 1 else "train"
  return "val" if scene % VAL_EVERY == VAL_EVERY - 1 else "train"


def sample_files(sid: str) -> dict[str, str]:
  """Paths of one sample's files, relative to the dataset root."""
  base = f"samples/{sid}"
  return {"height": f"{base}/height.exr", "gray": f"{base}/gray.png", "mask": f"{base}/mask.png",
          "record": f"{base}/record.json"}


def is_finished(out: Path, sid: str) -> bool:
  """A sample is finished iff its record (written last) reads and its files exist."""
  files = sample_files(sid)
  try:
    record = formats.read_json(out / files["record"])
  except atomic.FormatError:
    return False
  return record.get("id") == sid and all((out / files[k]).is_file() for k in ("height", "gray", "mask"))


def remove_leftovers(folder: Path, min_age_s: float = 0.0) -> int:
  """Deletes temporary files (gdc_jax.files.atomic.atomic_output's ``.<stem>.*.tmp*``) in a folder.

  `min_age_s` spares younger files: the dataset root is shared by shards, one
  of which may be writing its manifest right now.
  """
  count = 0
  if folder.is_dir():
    now = time.time()
    for path in folder.glob(".*.tmp*"):
      try:
        if now - path.stat().st_mtime >= min_age_s:
          path.unlink()
          count += 1
      except FileNotFoundError:
        pass
  return count


@dataclasses.dataclass
class SceneResult:
  """What generate_scene did for one scene: the ids it finished, seconds of render and relief."""
  scene: int
  finished: list[str]
  render_s: float = 0.0
  relief_s: float = 0.0


def generate_scene(out: Path, config: GenConfig, source: shapes_lib.ShapeSource, scene_index: int,
                   on_sample: Callable[[str], None] | None = None) -> SceneResult:
  """Renders and writes the unfinished views of one scene.

  Raises:
    shapes.MeshError: an object's mesh is unusable (and not skipped); the
      message names the file and the scene.
  """
  out = Path(out)
  views = range(config.views)
  todo = [v for v in views if not is_finished(out, sample_id(scene_index, v))]
  result = SceneResult(scene_index, [])
  if not todo:
    return result
  held_out = scene_index >= config.num_scenes
  scene = scene_lib.make_scene(source, config.seed, scene_index, config.views, held_out=held_out)
  try:
    posed = render_lib.pose_scene(source, scene)
  except shapes_lib.MeshError as e:
    raise shapes_lib.MeshError(f"{e} (scene {scene_index})") from e
  objects = [dict(obj, label=_portable_label(label, config)) for obj, label in
             zip(scene["objects"], posed.labels)]
  renderer = render_lib.Renderer(posed)
  split = split_of(scene_index, config.num_scenes)
  for view in todo:
    sid = sample_id(scene_index, view)
    folder = out / "samples" / sid
    folder.mkdir(parents=True, exist_ok=True)
    remove_leftovers(folder)
    camera = scene_lib.frame_camera(posed.points, scene["views"][view])
    t0 = time.perf_counter()
    image = renderer.render(camera, config.resolution, config.spp, seed=scene["render_seed"] + view)
    t1 = time.perf_counter()
    relief = basrelief.relief_from_normals(image.normals, image.coverage, image.depth,
                                           image.pixel_size, config.relief)
    t2 = time.perf_counter()
    result.render_s += t1 - t0
    result.relief_s += t2 - t1
    files = sample_files(sid)
    height = relief["height"]
    formats.write_exr(out / files["height"], height)
    formats.write_png(out / files["gray"], quantize.to_uint(height))
    formats.write_png(out / files["mask"], np.where(relief["mask"], 255, 0).astype(np.uint8))
    record = {
        "format": FORMAT, "id": sid, "scene": scene_index, "view": view, "split": split,
        "seed": config.seed, "scene_seed": scene["scene_seed"], "render_seed": scene["render_seed"] + view,
        "objects": objects, "source": source.describe(),
        "camera": dict(camera, projection="orthographic", resolution=config.resolution,
                       spp=int(np.ceil(np.sqrt(config.spp))) ** 2, variant=renderer.variant,
                       pixel_size=image.pixel_size),
        "compressor": config.relief.to_dict(),
        "stats": {"coverage": float(relief["mask"].mean()), "raw_range_px": relief["raw_range_px"],
                  "suppressed_edges": relief["suppressed_edges"]},
        "files": {k: Path(v).name for k, v in files.items() if k != "record"},
    }
    formats.write_json(out / files["record"], record)  # last: the "finished" marker.
    result.finished.append(sid)
    if on_sample is not None:
      on_sample(sid)
  return result


def _portable_label(label: str, config: GenConfig) -> str:
  """A mesh file relative to mesh_dir (records do not depend on where the folder lives)."""
  if config.mesh_dir and label.startswith(config.mesh_dir):
    return Path(label).relative_to(config.mesh_dir).as_posix()
  return label


def shard_indices(total: int, shard_index: int = 0, num_shards: int = 1) -> list[int]:
  """The s in [0, total) with s % num_shards == shard_index (scenes; maps in height_dataset)."""
  if not 0 <= shard_index < num_shards:
    raise errors.ConfigError(f"shard_index {shard_index} outside [0, num_shards = {num_shards})")
  return [s for s in range(total) if s % num_shards == shard_index]


def shard_scenes(config: GenConfig, shard_index: int = 0, num_shards: int = 1) -> list[int]:
  """The scenes of shard `shard_index` of `num_shards`, test scenes included (shard_indices)."""
  return shard_indices(config.num_scenes + config.test_scenes, shard_index, num_shards)


def check_config(out: Path, config: GenConfig) -> None:
  """Writes <out>/config.json, or checks that an existing one matches `config`.

  Call it only once every other check of the run has passed (a config.json
  written by a run that then fails would refuse the corrected rerun).
  """
  path = out / "config.json"
  wanted = config.to_dict()
  if path.is_file():
    existing = formats.read_json(path)
    if existing != wanted:
      diff = sorted(k for k in set(existing) | set(wanted) if existing.get(k) != wanted.get(k))
      raise errors.ConfigError(f"{out}: dataset was made with a different config (differs in "
                               f"{diff}); use the same flags to resume, or a new --out")
  else:
    formats.write_json(path, wanted)


def _sample_entry(out: Path, sid: str) -> dict[str, Any]:
  """The manifest entry of a finished sample: id, scene, view, split (from its record) and paths."""
  record = formats.read_json(out / sample_files(sid)["record"])
  return {"id": sid, "scene": record["scene"], "view": record["view"], "split": record["split"],
          **sample_files(sid)}


def _presets(config) -> dict[str, Any]:
  return {"name": config.preset, "config": config.to_dict()}


def _manifest(resolution: int, presets: dict[str, Any], samples: list[dict[str, Any]]) -> dict[str, Any]:
  """The manifest.json object; samples sorted by id (so it depends only on which are finished)."""
  return {"format": FORMAT, "resolution": resolution, "presets": presets,
          "samples": sorted(samples, key=lambda s: s["id"])}


def write_manifest(out: Path, config: GenConfig) -> dict[str, Any]:
  """Rebuilds <out>/manifest.json from the finished records (sorted by id)."""
  out = Path(out)
  samples = [_sample_entry(out, folder.name) for folder in sorted((out / "samples").glob("s*_v*"))
             if is_finished(out, folder.name)]
  manifest = _manifest(config.resolution, _presets(config), samples)
  formats.write_json(out / datasets.MANIFEST, manifest)
  return manifest


class ShardError(errors.ConfigError):
  """A manifest part that is missing, unfinished or from another run; str() names the shard."""


def part_path(out: str | Path, shard_index: int, num_shards: int) -> Path:
  """<out>/manifest.parts/shard-KKKKK-of-NNNNN.json."""
  return Path(out) / PARTS_DIR / f"shard-{shard_index:05d}-of-{num_shards:05d}.json"


def _rerun(shard_index: int, num_shards: int) -> str:
  return (f"run --shard_index {shard_index} --num_shards {num_shards} with the flags of the other "
          "shards, then --merge again")


def shard_index_from_env(environ: Mapping[str, str] = os.environ) -> int | None:
  """The shard index a job array gives this task (SHARD_INDEX_ENV), or None when none is set.

  Raises:
    errors.ConfigError: a value that is not a whole number >= 0, or two that disagree.
  """
  found = {name: environ[name] for name in SHARD_INDEX_ENV if environ.get(name, "") != ""}
  for name, value in found.items():
    if not value.isdigit():
      raise errors.ConfigError(f"{name} = {value!r}: need a whole number >= 0 for --shard_index")
  if len({int(v) for v in found.values()}) > 1:
    raise errors.ConfigError(f"{found}: the job array variables disagree; pass --shard_index")
  return int(next(iter(found.values()))) if found else None


def finish_run(out: Path, config, shard_index: int, num_shards: int,
               sample_ids: list[str]) -> dict[str, Any]:
  """Ends a run whose samples `sample_ids` are all finished.

  Unsharded (num_shards 1): rewrites manifest.json (write_manifest). Shard k
  of n > 1: writes only its part (part_path), which lists these samples, the
  config and the shard; merge_manifest_parts makes manifest.json from the parts.

  Returns:
    The manifest, or for a shard its part.
  """
  if num_shards == 1:
    return write_manifest(out, config)
  unfinished = [sid for sid in sample_ids if not is_finished(out, sid)]
  if unfinished:  # a bug, not a user error: the run should have made them
    raise RuntimeError(f"{out}: shard {shard_index} of {num_shards} ends with unfinished samples "
                       f"{unfinished[:5]}")
  part = {"format": PART_FORMAT, "shard_index": shard_index, "num_shards": num_shards,
          "expected": len(sample_ids), "resolution": config.resolution, "presets": _presets(config),
          "samples": sorted((_sample_entry(out, sid) for sid in sample_ids), key=lambda s: s["id"])}
  path = part_path(out, shard_index, num_shards)
  path.parent.mkdir(exist_ok=True)
  formats.write_json(path, part)
  return part


def _read_parts(out: Path) -> tuple[int, dict[int, dict[str, Any]]]:
  """(num_shards, {shard_index: part}) of <out>/manifest.parts, checked for one sharding."""
  folder = out / PARTS_DIR
  named = {}
  for path in sorted(folder.glob("shard-*-of-*.json")):
    match = _PART_NAME.fullmatch(path.name)
    if match:
      named[path] = (int(match[1]), int(match[2]))
  if not named:
    raise ShardError(f"{folder}: no manifest parts; the shards of a run with --num_shards N > 1 "
                     "write them (an unsharded run writes manifest.json itself)")
  counts = sorted({n for _, n in named.values()})
  if len(counts) > 1:
    raise ShardError(f"{folder}: parts of different shardings (num_shards {counts}); keep the parts "
                     "of one run, remove the others, and --merge again")
  parts = {}
  for path, (k, n) in named.items():
    part = formats.read_json(path)
    for field, wanted in (("format", PART_FORMAT), ("shard_index", k), ("num_shards", n)):
      if not isinstance(part, dict) or part.get(field) != wanted:
        got = part.get(field) if isinstance(part, dict) else part
        raise atomic.FormatError(f"{path}: field {field!r} is {got!r}, expected {wanted!r}")
    parts[k] = part
  return counts[0], parts


def merge_manifest_parts(out: str | Path) -> dict[str, Any]:
  """Writes <out>/manifest.json from the shards' parts; the same bytes as one unsharded run.

  The entries are rebuilt from the finished records (as write_manifest), so
  the result depends only on what is finished; merging again rewrites the same file.

  Raises:
    ShardError: no parts; a shard 0..n−1 without a part; a part whose samples
      are not all finished; parts of different num_shards, or whose config
      differs from another part's or from config.json. The message names the
      shard and the command that makes it.
    gdc_jax.files.atomic.FormatError: a part that does not read.
  """
  out = Path(out)
  num_shards, parts = _read_parts(out)
  missing = [k for k in range(num_shards) if k not in parts]
  if missing:
    raise ShardError("; ".join(f"shard {k} of {num_shards} has no manifest part "
                               f"({part_path(out, k, num_shards)}): {_rerun(k, num_shards)}"
                               for k in missing))
  first = parts[0]
  config_path = out / "config.json"
  if config_path.is_file() and first["presets"]["config"] != formats.read_json(config_path):
    raise ShardError(f"{part_path(out, 0, num_shards)}: made with a config other than "
                     f"{config_path}; remove the stale parts and rerun the shards")
  samples, seen = [], set()
  for k in range(num_shards):
    part = parts[k]
    for field in ("resolution", "presets"):
      if part.get(field) != first.get(field):
        raise ShardError(f"{part_path(out, k, num_shards)}: field {field!r} differs from shard 0's "
                         f"({part_path(out, 0, num_shards)}); the shards ran with different flags")
    ids = [s["id"] for s in part["samples"]]
    unfinished = [sid for sid in ids if not is_finished(out, sid)]
    if unfinished or len(ids) != part["expected"]:
      raise ShardError(f"shard {k} of {num_shards} is unfinished ({len(ids) - len(unfinished)} of "
                       f"{part['expected']} samples finished; not finished: {unfinished[:3]}): "
                       f"{_rerun(k, num_shards)}")
    if seen & set(ids):
      raise ShardError(f"{part_path(out, k, num_shards)}: samples {sorted(seen & set(ids))[:3]} "
                       "are listed by another shard's part too")
    seen.update(ids)
    samples.extend(_sample_entry(out, sid) for sid in ids)
  manifest = _manifest(first["resolution"], first["presets"], samples)
  formats.write_json(out / datasets.MANIFEST, manifest)
  return manifest


def combine_datasets(out: str | Path, parts: list[str]) -> dict[str, Any]:
  """Writes <out>/manifest.json listing the samples of the datasets <out>/<part>.

  Each part is a finished dataset folder inside `out` (e.g. one made from
  procedural shapes and one from a mesh folder). Ids become "<part>/<id>",
  paths "<part>/<path>", and scenes are renumbered part by part so splits by
  scene stay disjoint. The parts keep their own manifests.
  """
  out = Path(out)
  samples, resolutions, offset = [], set(), 0
  for part in parts:
    manifest = formats.read_json(out / part / datasets.MANIFEST)
    if manifest.get("format") != FORMAT:
      raise ValueError(f"{out / part / datasets.MANIFEST}: field 'format' is "
                       f"{manifest.get('format')!r}, expected {FORMAT!r}")
    resolutions.add(manifest["resolution"])
    scenes = [s["scene"] for s in manifest["samples"]]
    for s in manifest["samples"]:
      entry = dict(s, id=f"{part}/{s['id']}", scene=s["scene"] + offset)
      for key in ("height", "gray", "mask", "record"):
        entry[key] = f"{part}/{s[key]}"
      samples.append(entry)
    offset += max(scenes, default=-1) + 1
  manifest = {"format": FORMAT, "resolution": max(resolutions), "parts": list(parts),
              "samples": samples}
  formats.write_json(out / datasets.MANIFEST, manifest)
  return manifest


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int) -> None:
  """Makes this (worker) process get SIGTERM when its parent dies, and leave Ctrl-C to the parent.

  Linux: prctl(PR_SET_PDEATHSIG, SIGTERM) through ctypes; it fires when the
  thread that started the worker ends, which for the pools below is the
  main thread. Elsewhere only the check that the parent is still there.
  """
  signal.signal(signal.SIGINT, signal.SIG_IGN)
  if sys.platform.startswith("linux"):
    with contextlib.suppress(OSError, AttributeError):
      ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
  if os.getppid() != parent_pid:  # the parent died before prctl
    os._exit(1)  # pylint: disable=protected-access


def _init_worker(parent_pid: int, initializer: Callable | None, initargs: tuple) -> None:
  die_with_parent(parent_pid)
  if initializer is not None:
    initializer(*initargs)


@contextlib.contextmanager
def worker_pool(workers: int, initializer: Callable | None = None,
                initargs: tuple = ()) -> Iterator[concurrent.futures.ProcessPoolExecutor]:
  """A spawned ProcessPoolExecutor whose workers never outlive this process.

  They die with it (die_with_parent, even after a SIGKILL), and on any
  exception in the block, Ctrl-C and SIGTERM included, queued work is
  cancelled and the workers are terminated before the exception goes on.
  """
  pool = concurrent.futures.ProcessPoolExecutor(
      workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
      initargs=(os.getpid(), initializer, initargs))
  try:
    yield pool
  except BaseException:
    processes = list((getattr(pool, "_processes", None) or {}).values())  # no public API (3.11)
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
      process.terminate()
    for process in processes:
      process.join(timeout=10)
    raise
  pool.shutdown(wait=True)


_WORKER: dict[str, Any] = {}


def _worker_init(config: GenConfig) -> None:
  render_lib.select_variant()
  _WORKER["source"] = shapes_lib.make_source(config.mesh_dir, config.skip_bad_meshes,
                                             config.mesh_resolution)
  _WORKER["config"] = config


def _worker_scene(out: str, scene_index: int) -> SceneResult:
  return generate_scene(Path(out), _WORKER["config"], _WORKER["source"], scene_index)


def remove_sample_leftovers(out: Path, sample_ids) -> None:
  """Temporaries in the folders of these samples (after an interrupted run; nothing writes there)."""
  for sid in sample_ids:
    remove_leftovers(out / "samples" / sid)


def run_lock(out: Path, shard_index: int = 0, num_shards: int = 1):
  """The lock of a generation in `out` (gdc_jax.files.locks.hold): the folder's, or a shard's own.

  A second run on the same folder (or on the same shard of it) is refused
  with a one-line LockedError naming the first; the shards of one sharded
  run, which write into one folder at once, do not lock each other out.
  """
  if num_shards == 1:
    return locks.hold(out, "data generation")
  return locks.hold(out, f"data generation, shard {shard_index} of {num_shards}",
                    name=f"shard-{shard_index:05d}-of-{num_shards:05d}")


def start_run(out: Path, config) -> None:
  """Creates <out>/samples, writes or checks config.json (check_config), clears old leftovers.

  Only the old temporaries of the folders every shard writes to (the root,
  manifest.parts) go; a sample's own are cleared before it is written.
  """
  (out / "samples").mkdir(parents=True, exist_ok=True)
  check_config(out, config)
  for shared in (out, out / PARTS_DIR):
    remove_leftovers(shared, min_age_s=ROOT_LEFTOVER_AGE_S)


def generate_dataset(config: GenConfig, out: str | Path, shard_index: int = 0, num_shards: int = 1,
                     workers: int = 1, progress: bool = True,
                     on_sample: Callable[[str], None] | None = None) -> dict[str, Any]:
  """Makes (or completes) this shard's part of the dataset, then its manifest (finish_run).

  Args:
    config: what to generate.
    out: dataset root (created).
    shard_index, num_shards: this run handles scenes s with s % num_shards == shard_index;
      with num_shards > 1 it writes its manifest part, not manifest.json
      (merge_manifest_parts joins the parts).
    workers: processes (spawned; each renders whole scenes). 1 runs in-process.
    progress: show a tqdm bar (samples, samples/s).
    on_sample: called with each finished sample id (in-process runs only; tests
      use it to interrupt a run).

  Returns:
    {"manifest": the manifest (a shard's: its part), "generated": new samples, "skipped": already
     finished, "render_s", "relief_s": seconds spent in each stage}.
  """
  from absl import logging  # pylint: disable=g-import-not-at-top
  import tqdm  # pylint: disable=g-import-not-at-top

  out = Path(out)
  # Every check before anything is written: the shard, the mesh folder, the config.
  scenes = shard_scenes(config, shard_index, num_shards)
  source = shapes_lib.make_source(config.mesh_dir, config.skip_bad_meshes, config.mesh_resolution)
  # One run per folder, or per shard of a sharded run (the shards share the folder by design).
  with run_lock(out, shard_index, num_shards):
    start_run(out, config)
    total = len(scenes) * config.views
    done = sum(is_finished(out, sample_id(s, v)) for s in scenes for v in range(config.views))
    pending = [s for s in scenes if not all(is_finished(out, sample_id(s, v)) for v in range(config.views))]
    stats = {"generated": 0, "skipped": done, "render_s": 0.0, "relief_s": 0.0}
    bar = tqdm.tqdm(total=total, initial=done, unit="sample", disable=not progress, smoothing=0.1,
                    desc=f"shard {shard_index}/{num_shards}")

    def account(result: SceneResult):
      stats["generated"] += len(result.finished)
      stats["render_s"] += result.render_s
      stats["relief_s"] += result.relief_s

    try:
      if workers <= 1:
        render_lib.select_variant()

        def tick(sid):
          bar.update(1)
          if on_sample is not None:
            on_sample(sid)

        for s in pending:
          account(generate_scene(out, config, source, s, on_sample=tick))
      else:
        with worker_pool(workers, _worker_init, (config,)) as pool:
          futures = [pool.submit(_worker_scene, str(out), s) for s in pending]
          for future in concurrent.futures.as_completed(futures):
            result = future.result()
            account(result)
            bar.update(len(result.finished))
    except BaseException:
      remove_sample_leftovers(out, [sample_id(s, v) for s in pending for v in range(config.views)])
      raise
    finally:
      bar.close()
    manifest = finish_run(out, config, shard_index, num_shards,
                          [sample_id(s, v) for s in scenes for v in range(config.views)])
    if stats["generated"]:
      logging.info("generated %d samples (render %.2f s, relief %.2f s per sample)", stats["generated"],
                   stats["render_s"] / stats["generated"], stats["relief_s"] / stats["generated"])
    return dict(stats, manifest=manifest)
