r"""Makes a bas-relief dataset: python -m data_gen.make_dataset --out DIR [flags].

Presets (flags given explicitly override them):
  defaults  40 scenes × 2 views at 256², 16 spp, 5 test scenes: a few minutes
            on a 2-core CPU, procedural shapes unless --mesh_dir is given.
  paper     1000 scenes × 10 views at 1024², 16 spp, 4 test scenes (40 test
            maps): the paper's ~10,000 pairs (8,000 train / 2,000 val). Run it
            in shards, e.g. on 8 machines
              python -m data_gen.make_dataset --preset paper --out DIR \
                  --mesh_dir ModelNet10 --num_shards 8 --shard_index K
            and once more with any shard index afterwards to rebuild the full
            manifest (finished samples are skipped).

A rerun with the same flags resumes: finished samples are skipped. Every
flag and the mesh folder are checked before anything is written. Errors are
one line (exit 1; --debug or GDC_DEBUG=1 for the traceback), Ctrl-C exits
130; --workers processes end with this one.
"""

from __future__ import annotations

from absl import flags

from data_gen import basrelief
from data_gen import dataset
from gdc_jax import errors

_OUT = flags.DEFINE_string("out", None, "Dataset folder (created).", required=True)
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
_SHARD_INDEX = flags.DEFINE_integer("shard_index", 0, "This shard: scenes with s % num_shards == index.")
_NUM_SHARDS = flags.DEFINE_integer("num_shards", 1, "Number of shards.")
_WORKERS = flags.DEFINE_integer("workers", 1, "Processes (each renders whole scenes).", lower_bound=1)
_ALPHA = flags.DEFINE_float("alpha", None, "Gradient compression α (default: ReliefParams).")
_DETAIL_BOOST = flags.DEFINE_float("detail_boost", None, "Detail boost β (default: ReliefParams).")
_SCREEN = flags.DEFINE_float("screen_weight", None, "Screened-Poisson weight μ (default: ReliefParams).")


def main(argv):
  del argv
  relief_overrides = {"alpha": _ALPHA.value, "detail_boost": _DETAIL_BOOST.value,
                      "screen_weight": _SCREEN.value}
  relief = basrelief.ReliefParams(**{k: v for k, v in relief_overrides.items() if v is not None})
  config = dataset.GenConfig.from_preset(
      _PRESET.value, num_scenes=_NUM_SCENES.value, views=_VIEWS.value, resolution=_RESOLUTION.value,
      spp=_SPP.value, test_scenes=_TEST_SCENES.value, mesh_dir=_MESH_DIR.value,
      skip_bad_meshes=_SKIP_BAD.value, seed=_SEED.value, relief=relief)
  result = dataset.generate_dataset(config, _OUT.value, shard_index=_SHARD_INDEX.value,
                                    num_shards=_NUM_SHARDS.value, workers=_WORKERS.value)
  print(f"{_OUT.value}: {len(result['manifest']['samples'])} samples in the manifest "
        f"({result['generated']} new, {result['skipped']} already finished)")


if __name__ == "__main__":
  errors.run(main, "data_gen.make_dataset")
