r"""Makes a bas-relief dataset: python -m data_gen.make_dataset --out DIR [flags].

Presets (flags given explicitly override them):
  defaults  40 scenes × 2 views at 256², 16 spp, 5 test scenes: a few minutes
            on a 2-core CPU, procedural shapes unless --mesh_dir is given.
  paper     1000 scenes × 10 views at 1024², 16 spp, 4 test scenes (40 test
            maps): the paper's ~10,000 pairs (8,000 train / 2,000 val). Run it
            in shards, e.g. on 8 machines (K = 0..7)
              python -m data_gen.make_dataset --preset paper --out DIR \
                  --mesh_dir ModelNet10 --num_shards 8 --shard_index K
            then, once all have finished,
              python -m data_gen.make_dataset --merge DIR

Sharding: with --num_shards N > 1 a shard writes only its manifest part
(DIR/manifest.parts/); --merge DIR checks that all N parts are there and
finished and writes DIR/manifest.json (byte-identical to one unsharded run's;
a missing or unfinished shard is an error naming it). Without --shard_index,
a sharded run takes it from $SLURM_ARRAY_TASK_ID or $JOB_COMPLETION_INDEX
(a SLURM array task, a Kubernetes indexed job).

A rerun with the same flags resumes: finished samples are skipped. Every
flag and the mesh folder are checked before anything is written. A second
run on the same --out (or the same shard of it) while the first runs is
refused on one line naming the first's pid and command (the folder's lock,
data_gen.dataset.run_lock; the shards of one run do not lock each other out). Errors are
one line (exit 1; --debug or GDC_DEBUG=1 for the traceback), Ctrl-C exits
130; --workers processes end with this one.
"""

from __future__ import annotations

from absl import flags

from data_gen import basrelief
from data_gen import dataset
from gdc_jax import errors

_OUT = flags.DEFINE_string("out", None, "Dataset folder (created); required unless --merge.")
_MERGE = flags.DEFINE_string("merge", None, "Instead of generating: write DIR/manifest.json from the "
                             "manifest parts of the shards of a sharded run.")
_PRESET = flags.DEFINE_enum("preset", "defaults", sorted(dataset.PRESETS), "Preset of the values below.")
_NUM_SCENES = flags.DEFINE_integer("num_scenes", None, "Train + val scenes (default: preset).")
_VIEWS = flags.DEFINE_integer("views", None, "Viewpoints per scene (default: preset).")
_RESOLUTION = flags.DEFINE_integer("resolution", None, "Image side in pixels (default: preset).")
_SPP = flags.DEFINE_integer("spp", None, "Samples per pixel, rounded up to a square (default: preset).")
_TEST_SCENES = flags.DEFINE_integer("test_scenes", None, "Scenes of held-out meshes (default: preset).")
_MESH_DIR = flags.DEFINE_string("mesh_dir", None,
                                "Folder of meshes (ModelNet layout or any .off/.obj/.ply/.stl tree); "
                                "default: built-in procedural shapes.")
_SKIP_BAD = flags.DEFINE_bool("skip_bad_meshes", False, "Skip unreadable meshes with a warning.")
_SEED = flags.DEFINE_integer("seed", 0, "Global seed.")
_SHARD_INDEX = flags.DEFINE_integer("shard_index", None,
                                    "This shard: scenes with s % num_shards == index (default: 0, or "
                                    "with --num_shards > 1 the first of $SLURM_ARRAY_TASK_ID, "
                                    "$JOB_COMPLETION_INDEX that is set).")
_NUM_SHARDS = flags.DEFINE_integer("num_shards", 1, "Number of shards.")
_WORKERS = flags.DEFINE_integer("workers", 1, "Processes (each renders whole scenes).", lower_bound=1)
_ALPHA = flags.DEFINE_float("alpha", None, "Gradient compression α (default: ReliefParams).")
_DETAIL_BOOST = flags.DEFINE_float("detail_boost", None, "Detail boost β (default: ReliefParams).")
_SCREEN = flags.DEFINE_float("screen_weight", None, "Screened-Poisson weight μ (default: ReliefParams).")


def shard_index(flag_value: int | None, num_shards: int) -> int:
  """--shard_index, else (sharded runs only) the job array's index, else 0."""
  if flag_value is not None:
    return flag_value
  if num_shards == 1:
    return 0
  from_env = dataset.shard_index_from_env()
  if from_env is None:
    raise errors.ConfigError(f"--num_shards {num_shards} needs --shard_index (or one of "
                             f"{', '.join(dataset.SHARD_INDEX_ENV)} set)")
  return from_env


def main(argv):
  """python -m data_gen.make_dataset: generates a shard, or merges the manifest parts (--merge)."""
  del argv
  if _MERGE.value is not None:
    if _OUT.value is not None:
      raise errors.ConfigError("--merge DIR writes the manifest of DIR; give it without --out")
    manifest = dataset.merge_manifest_parts(_MERGE.value)
    print(f"{_MERGE.value}: {len(manifest['samples'])} samples in the manifest")
    return
  if _OUT.value is None:
    raise errors.ConfigError("--out is required (or --merge DIR)")
  relief_overrides = {"alpha": _ALPHA.value, "detail_boost": _DETAIL_BOOST.value,
                      "screen_weight": _SCREEN.value}
  relief = basrelief.ReliefParams(**{k: v for k, v in relief_overrides.items() if v is not None})
  config = dataset.GenConfig.from_preset(
      _PRESET.value, num_scenes=_NUM_SCENES.value, views=_VIEWS.value, resolution=_RESOLUTION.value,
      spp=_SPP.value, test_scenes=_TEST_SCENES.value, mesh_dir=_MESH_DIR.value,
      skip_bad_meshes=_SKIP_BAD.value, seed=_SEED.value, relief=relief)
  index = shard_index(_SHARD_INDEX.value, _NUM_SHARDS.value)
  result = dataset.generate_dataset(config, _OUT.value, shard_index=index,
                                    num_shards=_NUM_SHARDS.value, workers=_WORKERS.value)
  where = ("the manifest" if _NUM_SHARDS.value == 1 else
           f"shard {index} of {_NUM_SHARDS.value}'s part (--merge {_OUT.value} once all are done)")
  print(f"{_OUT.value}: {len(result['manifest']['samples'])} samples in {where} "
        f"({result['generated']} new, {result['skipped']} already finished)")


if __name__ == "__main__":
  errors.run(main, "data_gen.make_dataset")
