r"""Trains, measures and exports the release model (gdc_jax/weights/default).

  python -m experiments.release --config experiments/configs/release.py --workdir runs/release

Steps, each resumable (a rerun skips what is finished):
  1. data: <workdir>/data/procedural and, when the mesh folder exists,
     <workdir>/data/meshes (data_gen), combined under <workdir>/data/manifest.json;
  2. training: gdc_jax.train.train_and_evaluate(config, <workdir>/train);
  3. evaluation of the best model against the 8-bit input and every
     baseline (tuned on the val split): in-domain on the val split and
     out-of-domain on ../shared/data/heightmaps (256² top-left crops), in
     <workdir>/eval_val and <workdir>/eval_heightmaps;
  4. export (--export, default gdc_jax/weights/default): the model directory
     plus config.json, metrics.jsonl and the evaluation reports.
"""

from pathlib import Path
import shutil

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from data_gen import dataset as data_gen_dataset
from gdc_jax import evaluation
from gdc_jax import io
from gdc_jax import train

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EXPORT = REPO / "gdc_jax" / "weights" / "default"
BASELINES = ("gaussian", "bilateral", "tv", "nlm", "wavelet", "guided", "bm3d", "box",
             "box_thin_plate")

_CONFIG = config_flags.DEFINE_config_file("config", str(REPO / "experiments/configs/release.py"),
                                          "Release config.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/release", "Run directory.")
_EXPORT = flags.DEFINE_string("export", str(DEFAULT_EXPORT), "Where to put the shipped model.")
_SKIP_TRAIN = flags.DEFINE_bool("skip_train", False, "Evaluate and export the existing best model.")
_EVAL_MAX = flags.DEFINE_integer("eval_max_images", 24, "In-domain evaluation images (val split).")


def make_data(config, data_dir: Path) -> Path:
  """Steps 1: procedural + mesh datasets under one manifest."""
  parts = []
  sources = [("procedural", None)]
  mesh_dir = (REPO / config.release_mesh_dir).resolve()
  if mesh_dir.is_dir():
    sources.append(("meshes", str(mesh_dir)))
  else:
    logging.warning("%s not found: the release data has procedural shapes only", mesh_dir)
  for part, source in sources:
    gen = data_gen_dataset.GenConfig.from_preset(
        "defaults", num_scenes=config.release_scenes, views=config.release_views,
        resolution=config.release_resolution, test_scenes=config.release_test_scenes,
        mesh_dir=source, skip_bad_meshes=source is not None, seed=config.seed)
    data_gen_dataset.generate_dataset(gen, data_dir / part)
    parts.append(part)
  data_gen_dataset.combine_datasets(data_dir, parts)
  return data_dir


def evaluate_model(model_dir: Path, data_dir: Path, workdir: Path) -> dict:
  """Step 3: the release model against the 8-bit input and every baseline."""
  val_images = evaluation.load_split(data_dir, "val", 128, "center", 8)
  methods = evaluation.baseline_methods(
      BASELINES, tune=True, val_images=val_images, metric="psnr",
      cache_path=workdir / evaluation.TUNED_PARAMS_JSON, source=f"{data_dir}:val")
  methods.append(evaluation.checkpoint_method("gdcnet", model_dir))
  reports = {}
  test_sets = [("eval_val", "in-domain: val split, 256² crops centred on the relief",
                evaluation.load_split(data_dir, "val", 256, "center", _EVAL_MAX.value))]
  heightmaps = REPO.parent / "shared" / "data" / "heightmaps"
  if heightmaps.is_dir():
    test_sets.append(("eval_heightmaps", "out-of-domain: ../shared/data/heightmaps, top-left 256²",
                      evaluation.load_folder(heightmaps, 256, "top-left")))
  for key, title, images in test_sets:
    report = evaluation.run(images, methods, workdir / key, title=title, progress=True)
    print(f"\n## {title}\n")
    print(evaluation.summary_markdown(report["summary"]))
    reports[key] = report
  return reports


def export(train_dir: Path, workdir: Path, target: Path) -> None:
  """Step 4: copy the best model, its config, log and evaluation reports."""
  staging = target.with_name(f".{target.name}.staging")
  shutil.rmtree(staging, ignore_errors=True)
  shutil.copytree(train_dir / "best_model", staging)
  for name in ("config.json", "metrics.jsonl", "results.json"):
    if (train_dir / name).is_file():  # results.json only once training has finished
      shutil.copy2(train_dir / name, staging / name)
  for key in ("eval_val", "eval_heightmaps"):
    if (workdir / key).is_dir():
      shutil.copytree(workdir / key, staging / key)
  shutil.rmtree(target, ignore_errors=True)
  staging.rename(target)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = _CONFIG.value
  workdir = Path(_WORKDIR.value).absolute()
  workdir.mkdir(parents=True, exist_ok=True)
  data_dir = make_data(config, workdir / "data")
  train_dir = workdir / "train"
  if not _SKIP_TRAIN.value:
    with config.unlocked():
      config.dataset_dir = str(data_dir)
    results = train.train_and_evaluate(config, str(train_dir))
    logging.info("training: %s", results)
  evaluate_model(train_dir / "best_model", data_dir, workdir)
  export(train_dir, workdir, Path(_EXPORT.value))
  io.write_text(workdir / "EXPORTED", f"{_EXPORT.value}\n")
  print(f"exported the release model to {_EXPORT.value}")


if __name__ == "__main__":
  app.run(main)
