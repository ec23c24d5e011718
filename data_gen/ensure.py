"""The dataset a run trains on: config.dataset_dir, or a procedural one made once with data_gen.

The mains (experiments.train, experiments.ablate_losses, experiments.release)
call :func:`ensure_dataset` and hand the folder to the library as
``config.dataset_dir``; gdc_jax itself never makes data.

Config fields read (experiments/configs/default.py):
  dataset_dir            a finished dataset to use as is ('' to make one)
  generate_scenes        train + val scenes (80/20 by scene, data_gen.dataset.split_of)
  generate_views         viewpoints per scene
  generate_resolution    image side, pixels
  generate_test_scenes   extra held-out scenes (split 'test')
  generate_mesh_dir      '' → one dataset of procedural shapes in `target`;
                         a folder → <target>/procedural and, when the folder
                         exists, <target>/meshes (unreadable meshes skipped),
                         combined under <target>/manifest.json
  generate_mesh_extra    ((side, scenes, test_scenes), ...): more mesh parts,
                         <target>/meshes_<side>, rendered at that side (e.g. 512,
                         1024) with generate_views views and the seed + side
  generate_workers       data_gen processes
  generate_height_maps   > 0: also <target>/heights, that many procedural height
                         maps (data_gen.height_dataset: terrain and relief
                         textures, no render), combined with the rest
  generate_height_resolution, generate_height_families (comma-separated, '': all)
  progress_bar           show a tqdm bar
  seed                   the generation seed

Every field is checked (:func:`check_generation`) before anything is made,
together with what the training needs of the images: eval_crop and patch
no larger than the generated side.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from absl import logging
import jax

from data_gen import dataset as dataset_lib
from data_gen import height_dataset
from gdc_jax import errors
from gdc_jax.files import datasets

PROCEDURAL_PART = "procedural"
MESH_PART = "meshes"
HEIGHT_PART = "heights"


def gen_config(config, mesh_dir: str | None = None, extra: tuple[int, int, int] | None = None
               ) -> dataset_lib.GenConfig:
  """The data_gen GenConfig of the config's generate_* fields ('defaults' preset otherwise).

  `extra` = (side, scenes, test_scenes) of a generate_mesh_extra part replaces
  the resolution, the scene counts and offsets the seed by the side.
  """
  side, scenes, test_scenes = extra or (int(config.generate_resolution),
                                        int(config.generate_scenes),
                                        int(config.generate_test_scenes))
  return dataset_lib.GenConfig.from_preset(
      "defaults", num_scenes=int(scenes), views=int(config.generate_views), resolution=int(side),
      test_scenes=int(test_scenes), mesh_dir=mesh_dir, skip_bad_meshes=mesh_dir is not None,
      seed=int(config.seed) + (int(side) if extra else 0))


def mesh_extras(config) -> list[tuple[int, int, int]]:
  """config.generate_mesh_extra as (side, scenes, test_scenes) triples; ConfigError if malformed."""
  extras = []
  for entry in config.generate_mesh_extra:
    if len(entry) != 3 or not all(isinstance(v, int) and v >= 0 for v in entry) or entry[1] < 1:
      raise errors.ConfigError(f"config.generate_mesh_extra entry {entry!r}: need (side, scenes >= 1,"
                               " test_scenes >= 0) integers")
    extras.append(tuple(entry))
  return extras


def height_config(config) -> height_dataset.HeightConfig:
  """The HeightConfig of the generate_height_* fields (maps split like scenes, 1 in 8 extra for test)."""
  families = [f.strip() for f in str(config.generate_height_families).split(",") if f.strip()]
  maps = int(config.generate_height_maps)
  return height_dataset.HeightConfig(
      families=tuple(families) or height_dataset.DEFAULT_FAMILIES, num_maps=maps,
      test_maps=-(-maps // 8) if config.generate_test_scenes else 0,
      resolution=int(config.generate_height_resolution), seed=int(config.seed))


def check_generation(config) -> None:
  """Raises errors.ConfigError for generate_* fields that cannot make a dataset the run can use."""
  gen = gen_config(config)
  sides = {"generate_resolution": gen.resolution}
  if int(config.generate_height_maps) < 0:
    raise errors.ConfigError(f"config.generate_height_maps = {config.generate_height_maps}: "
                             "need >= 0")
  if config.generate_height_maps:
    sides["generate_height_resolution"] = height_config(config).resolution
  for extra in mesh_extras(config):
    sides["generate_mesh_extra side"] = gen_config(config, "", extra).resolution
  for field, side in sides.items():
    for need in ("eval_crop", "patch"):
      if int(config[need]) > side:
        raise errors.ConfigError(f"config.{need} = {config[need]} is larger than config.{field} "
                                 f"= {side}: the images to be made could not hold it")


def _parts(config) -> list[tuple[str, Any]]:
  """(folder, what makes it) of each dataset part; one procedural part alone is the whole dataset."""
  parts = [(PROCEDURAL_PART, gen_config(config))]
  if config.generate_mesh_dir:
    mesh_dir = Path(config.generate_mesh_dir)
    if mesh_dir.is_dir():
      parts.append((MESH_PART, gen_config(config, str(mesh_dir))))
      parts += [(f"{MESH_PART}_{extra[0]}", gen_config(config, str(mesh_dir), extra))
                for extra in mesh_extras(config)]
    else:
      logging.warning("config.generate_mesh_dir = %s is not a folder: the dataset has procedural "
                      "shapes only", mesh_dir)
  if config.generate_height_maps:
    parts.append((HEIGHT_PART, height_config(config)))
  if len(parts) == 1 and not config.generate_mesh_dir:
    return [("", parts[0][1])]  # the layout of a procedural-only dataset: no part folder
  return parts


def _generate(config, target: Path) -> None:
  """Makes (or completes) the dataset of `config` in `target` (see the module docstring)."""
  workers, progress = int(config.generate_workers), bool(config.progress_bar)
  start = time.perf_counter()
  parts = _parts(config)
  for part, part_config in parts:
    logging.info("Generating %s", target / part)
    if isinstance(part_config, height_dataset.HeightConfig):
      height_dataset.generate_height_dataset(part_config, target / part, workers=workers,
                                             progress=progress)
    else:
      dataset_lib.generate_dataset(part_config, target / part, workers=workers, progress=progress)
  if parts[0][0]:
    dataset_lib.combine_datasets(target, [part for part, _ in parts])
  logging.info("Generated the dataset in %s in %.1f s", target, time.perf_counter() - start)


def ensure_dataset(config, target: str | Path) -> Path:
  """config.dataset_dir if set, else a dataset made once in `target` (process 0 writes it).

  A dataset is finished iff its manifest exists, so a rerun reuses it and an
  interrupted generation resumes (data_gen skips finished samples). In a
  multi-host run every process waits until process 0 has written it.

  Returns:
    the dataset folder, to set as config.dataset_dir.
  """
  if config.dataset_dir:
    return Path(config.dataset_dir)
  check_generation(config)
  target = Path(target).absolute()
  if not (target / datasets.MANIFEST).is_file() and jax.process_index() == 0:
    _generate(config, target)
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils  # pylint: disable=g-import-not-at-top

    multihost_utils.sync_global_devices("data_gen.ensure_dataset")
  return target
