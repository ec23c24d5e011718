"""Evaluates checkpoints and classical baselines on a test set: a thin main over gdc_jax.evaluation.

  # A dataset's test split, two checkpoints, baselines tuned on its val split
  # (tuning and scoring on one split is refused: --allow_tuning_on_the_scored_split):
  python -m experiments.evaluate --dataset_dir runs/tiny/dataset --split test \
      --checkpoint normal=runs/tiny --checkpoint height=runs/height \
      --baselines nlm,bm3d,box --out_dir runs/eval

  # Any folder of float height maps (.npy/.exr/16-bit .png/.tif), top-left 256² crops,
  # baselines tuned on the val split of --tune_dataset (never on the test maps):
  python -m experiments.evaluate --folder ../shared/data/heightmaps --crop 256 \
      --checkpoint normal=runs/tiny --baselines tv,nlm,bm3d,box \
      --tune_dataset runs/tiny/dataset --out_dir runs/eval_heightmaps

  # The same under another test condition (gdc_jax.evaluation.testsets.degrade): 10-bit
  # inputs, or JPEG at quality 75; the baselines are tuned on val inputs of that condition:
  python -m experiments.evaluate ... --bits 10
  python -m experiments.evaluate ... --jpeg_quality 75 --checkpoint jpeg=gdc_jax/weights/jpeg

Writes to --out_dir: summary.md/.csv (averages), per_image.md/.csv,
psnr_histogram.png (the paper's Fig. 7), closeups/*.png (lit renderings) and
tuned_params.json (the baselines' tuned parameters, reused by later runs on
the same validation images).

The baselines are tuned on the val split of --tune_dataset (default
--dataset_dir). Scoring them on that same split would flatter them, so
`--split val` with tuning on the same dataset is refused unless
--allow_tuning_on_the_scored_split says it is meant.
"""

from pathlib import Path

from absl import app
from absl import flags
from absl import logging

from gdc_jax.evaluation import baselines
from gdc_jax import errors
from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import reports
from gdc_jax.evaluation import scoring
from gdc_jax.evaluation import testsets
from gdc_jax.files import datasets

_DATASET = flags.DEFINE_string("dataset_dir", None, "A data_gen dataset to test on (with --split).")
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test"], "Split of --dataset_dir.")
_PART = flags.DEFINE_string("part", None, "Only this part of a combined --dataset_dir (e.g. "
                            "meshes, meshes_1024), for the test and the tuning images alike.")
_FOLDER = flags.DEFINE_string("folder", None, "A folder of float height maps to test on instead.")
_CHECKPOINTS = flags.DEFINE_multi_string(
    "checkpoint", [], "name=path of a model directory or training workdir (repeatable).")
_BASELINES = flags.DEFINE_list("baselines", [], "Baselines (gdc_jax.evaluation.baselines.BASELINES names).")
_TUNE = flags.DEFINE_boolean("tune", True, "Tune the baselines on validation images "
                             "(else use their registry defaults).")
_TUNE_DATASET = flags.DEFINE_string("tune_dataset", None,
                                    "Dataset whose val split tunes the baselines "
                                    "(default: --dataset_dir).")
_ALLOW_SAME_SPLIT = flags.DEFINE_boolean(
    "allow_tuning_on_the_scored_split", False,
    "Allow tuning the baselines on the very images they are scored on (--split val of the "
    "tuning dataset); their scores are then optimistic.")
_TUNE_METRIC = flags.DEFINE_enum("tune_metric", "psnr", list(baselines.METRICS), "Tuning metric.")
_TUNE_MAX = flags.DEFINE_integer("tune_max_images", 4, "Validation images used for tuning (0: all).",
                                 lower_bound=0)
_TUNE_CROP = flags.DEFINE_integer("tune_crop", 128, "Side of the validation crops (0: whole).",
                                  lower_bound=0)
_CROP = flags.DEFINE_integer("crop", 0, "Crop test images to this side (0: whole images).",
                             lower_bound=0)
_ANCHOR = flags.DEFINE_enum("crop_anchor", None, list(datasets.CROP_ANCHORS),
                            "Crop position (default: top-left for --folder, "
                            "centre of the relief for --dataset_dir).")
_MAX_IMAGES = flags.DEFINE_integer("max_images", 0, "Use at most this many test images (0: all).",
                                   lower_bound=0)
_BITS = flags.DEFINE_integer("bits", 8, "Test condition: quantize the surfaces to this many bits "
                             "(1..16; gdc_jax.evaluation.testsets.degrade), tuning images too.",
                             lower_bound=1, upper_bound=16)
_JPEG_QUALITY = flags.DEFINE_integer("jpeg_quality", 0, "Test condition: JPEG the 8-bit inputs "
                                     "at this quality (1..100; 0: none), tuning images too, "
                                     "over the wider grids of gdc_jax.evaluation.baselines.JPEG_GRIDS.",
                                     lower_bound=0, upper_bound=100)
_CLOSEUPS = flags.DEFINE_integer("closeups", 4, "Images with lit close-up renderings.",
                                 lower_bound=0)
_CLOSEUP_PX = flags.DEFINE_integer("closeup_px", 96, "Side of the close-ups in pixels.",
                                   lower_bound=1)
_REFINE = flags.DEFINE_boolean("refine", False, "Also score each checkpoint with the cell "
                               "refinement of its refine.json (row '<name>+refine').")
_PROJECT = flags.DEFINE_boolean("jpeg_projection", True, "Under --jpeg_quality, project the "
                                "checkpoints' outputs onto the JPEG's quantization cells "
                                "(gdc_jax.core.jpeg.project_coefficients), as `gdc restore` does.")
_TILE = flags.DEFINE_integer("tile", 0, "Inference tile side (0: gdc_jax.restoration.inference "
                             "default).", lower_bound=0)
_OUT = flags.DEFINE_string("out_dir", None, "Output folder.")
flags.mark_flags_as_required(["out_dir"])


# Flag values checked as they are parsed (absl validators: one line, exit 1, before main).


def check_baselines(names: list[str]) -> bool:
  """--baselines: registered names (gdc_jax.evaluation.baselines.BASELINES), each once."""
  unknown = [name for name in names if name not in baselines.BASELINES]
  if unknown:
    raise flags.ValidationError(f"unknown baseline {unknown[0]!r}; known: "
                                f"{', '.join(sorted(baselines.BASELINES))}")
  if len(set(names)) < len(names):
    raise flags.ValidationError("a baseline is named twice")
  return True


def check_checkpoints(specs: list[str]) -> bool:
  """--checkpoint: name=path (or a path), each name once."""
  names = []
  for spec in specs:
    try:
      name, _ = comparators.parse_named_path(spec)
    except ValueError as e:
      raise flags.ValidationError(str(e)) from e
    names.append(name)
  twice = sorted({name for name in names if names.count(name) > 1})
  if twice:
    raise flags.ValidationError(f"the name {twice[0]!r} is given twice; give each checkpoint "
                                "its own (name=path)")
  return True


def check_condition(values: dict) -> bool:
  """--jpeg_quality (JPEG is of 8-bit images) with --bits 8 only."""
  if values["jpeg_quality"] and values["bits"] != 8:
    raise flags.ValidationError("JPEG inputs are 8-bit: give --bits 8 (the default) with "
                                "--jpeg_quality")
  return True


flags.register_validator("baselines", check_baselines)
flags.register_validator("checkpoint", check_checkpoints)
flags.register_multi_flags_validator(["bits", "jpeg_quality"], check_condition)


def check_tuning_split(dataset_dir: str | None, split: str, tune_dataset: str | None,
                       tuning: bool, allowed: bool) -> None:
  """Refuses to tune the baselines on the split they are scored on (unless allowed).

  Tuning uses the val split of tune_dataset (default dataset_dir); scoring
  uses `split` of dataset_dir.
  """
  if not (tuning and dataset_dir and split == "val") or allowed:
    return
  tune = Path(tune_dataset or dataset_dir).resolve()
  if tune == Path(dataset_dir).resolve():
    raise app.UsageError(
        f"--split val of {dataset_dir} is also where the baselines are tuned: they would be "
        "scored on their own tuning images. Score --split test, tune on another "
        "--tune_dataset, pass --notune, or --allow_tuning_on_the_scored_split")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  if bool(_DATASET.value) == bool(_FOLDER.value):
    raise app.UsageError("give exactly one of --dataset_dir and --folder")
  tuning = bool(_BASELINES.value and _TUNE.value)
  check_tuning_split(_DATASET.value, _SPLIT.value, _TUNE_DATASET.value, tuning,
                     _ALLOW_SAME_SPLIT.value)
  tune_dataset = _TUNE_DATASET.value or _DATASET.value
  if tuning and not tune_dataset:
    raise app.UsageError("tuning the baselines needs --tune_dataset (a dataset with a val "
                         "split), or --notune for their defaults")
  out_dir = Path(_OUT.value)
  if out_dir.exists() and not out_dir.is_dir():
    raise errors.ConfigError(f"--out_dir={out_dir}: not a folder")

  # Every input is read before the first write: test and tuning images, checkpoints.
  crop = _CROP.value or None
  if _FOLDER.value:
    images = testsets.load_folder(_FOLDER.value, crop, _ANCHOR.value or "top-left",
                                    _MAX_IMAGES.value or None)
  else:
    images = datasets.load_split(_DATASET.value, _SPLIT.value, crop, _ANCHOR.value or "center",
                                   _MAX_IMAGES.value or None, part=_PART.value)
  condition = {"bits": _BITS.value, "jpeg_quality": _JPEG_QUALITY.value}
  images = [testsets.degrade(im, **condition) for im in images]
  label = testsets.condition_label(**condition)
  logging.info("%d test images (%s)", len(images), label)
  val_images, source = [], ""
  if tuning:
    val_images = datasets.load_split(tune_dataset, "val", _TUNE_CROP.value or None, "center",
                                       _TUNE_MAX.value or None, part=_PART.value)
    val_images = [testsets.degrade(im, **condition) for im in val_images]
    source = f"{Path(tune_dataset).absolute()}:{_PART.value or ''}:val:{label}"
  checkpoints = []  # loaded now: a missing or unreadable checkpoint fails before out_dir is made
  for spec in _CHECKPOINTS.value:
    name, path = comparators.parse_named_path(spec)
    kwargs = {"tile": _TILE.value or None, "jpeg_projection": _PROJECT.value}
    checkpoints.append(comparators.checkpoint_method(name, path, **kwargs))
    if _REFINE.value:
      checkpoints.append(comparators.checkpoint_method(f"{name}+refine", path, refine=True,
                                                       **kwargs))

  out_dir.mkdir(parents=True, exist_ok=True)
  methods = comparators.baseline_methods(
      _BASELINES.value, tune=_TUNE.value, val_images=val_images, metric=_TUNE_METRIC.value,
      cache_path=out_dir / comparators.TUNED_PARAMS_JSON, source=source,
      grids=baselines.JPEG_GRIDS if _JPEG_QUALITY.value else None) + checkpoints

  part = f" part {_PART.value}" if _PART.value else ""
  title = f"{_FOLDER.value or f'{_DATASET.value} ({_SPLIT.value}{part})'}" + (
      f", {crop}² crops" if crop else "") + f", {label} inputs"
  # The input row under a condition is that condition's input, not the 8-bit one.
  labels = {} if label == testsets.condition_label() else {
      scoring.INPUT_METHOD: f"{label} input"}
  report = reports.run(images, methods, out_dir, num_closeups=_CLOSEUPS.value,
                          closeup_px=_CLOSEUP_PX.value, title=title, labels=labels, progress=True)
  print(reports.summary_markdown(report["summary"], labels))
  logging.info("wrote %d files to %s", len(report["files"]), out_dir)


if __name__ == "__main__":
  errors.run(main, "experiments.evaluate")
