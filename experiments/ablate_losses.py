"""The loss ablation (the paper's Tables 1–2): a thin main over experiments.recipes.ablation.run_ablation.

  python -m experiments.ablate_losses --config experiments/configs/ablation_tiny.py \
      --workdir runs/ablation_tiny

Makes the dataset with data_gen in <workdir>/dataset when config.dataset_dir
is empty, then trains GDCNet with the losses of config.losses (by default the
paper's height, Laplacian, gradient, unbounded as in the paper, and normal,
bounded) under one config, evaluates each
with the tuned baselines on the in-domain test split and on
../shared/data/heightmaps when present (config.ablation.ood_dir = 'auto'),
and writes <workdir>/report.md, ablation.csv, training.csv and the figures.
Rerunning with the same --workdir resumes the trainings and reuses the
dataset and the tuned baseline parameters.

config.losses takes any loss spec of gdc_jax.core.losses: a weighted sum
(--config.losses="('normal','normal+0.01*laplacian')") or a loss of your
own, registered in gdc_jax.core.losses.LOSSES by the config file itself
(the main loads it before it checks the config), e.g. a file
my_ablation.py that imports ablation_tiny and your loss module:

  def get_config():
    my_losses.register()                # losses.LOSSES["robust_normal"] = ...
    config = ablation_tiny.get_config()
    config.losses = (*config.losses, "robust_normal")
    return config
"""

import os
from pathlib import Path

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

from data_gen import ensure
from experiments.recipes import ablation
from gdc_jax import errors
from gdc_jax.evaluation import baselines
from gdc_jax.files import datasets
from gdc_jax.training import train

REPO = Path(__file__).resolve().parents[1]
# What config.ablation.ood_dir = 'auto' means: the project's real height maps, when present.
DEFAULT_OOD_DIR = REPO.parent / "shared" / "data" / "heightmaps"

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for the runs, tables and figures.")
# With a default file, ml_collections applies the --config.<field> overrides here, on import.
with errors.flag_errors("experiments.ablate_losses"):
  _CONFIG = config_flags.DEFINE_config_file(
      "config", str(REPO / "experiments" / "configs" / "ablation_tiny.py"),
      "Ablation configuration file (default: the repository's ablation_tiny.py, wherever "
      "the command runs from).",
      lock_config=True)
flags.mark_flags_as_required(["workdir"])


def resolve_ood_dir(setting: str, default: Path = DEFAULT_OOD_DIR) -> str:
  """config.ablation.ood_dir with 'auto' replaced by `default` if it is a folder, else ''."""
  if setting == ablation.OOD_AUTO:
    return str(default) if default.is_dir() else ""
  return setting


def _refuse(field: str, value, need: str) -> None:
  raise errors.ConfigError(f"config.{field} = {value!r}: {need}")


def check_config(config) -> None:
  """Refuses an ablation config that could not reach its report (errors.ConfigError).

  The error names the field and the value. Checked before a dataset is made
  or a loss trained: the training fields (train.check_config), config.losses
  (loss specs of gdc_jax.core.losses, each once: ablation.check_losses) and
  config.ablation: baselines, tuning metric, test
  split, crops and counts (whole numbers >= 0; closeup_px >= 1) and ood_dir
  (a folder, '' or 'auto').
  """
  train.check_config(config)
  try:
    ablation.check_losses(config.losses)
  except ValueError as error:
    raise errors.ConfigError(str(error)) from None
  ab = config.ablation
  unknown = [name for name in ab.baselines if name not in baselines.BASELINES]
  if unknown:
    _refuse("ablation.baselines", tuple(ab.baselines),
            f"unknown baseline {unknown[0]!r}; known: {', '.join(sorted(baselines.BASELINES))}")
  if ab.tune_metric not in baselines.METRICS:
    _refuse("ablation.tune_metric", ab.tune_metric, f"use one of {', '.join(baselines.METRICS)}")
  if ab.test_split not in datasets.SPLITS:
    _refuse("ablation.test_split", ab.test_split, f"use one of {', '.join(datasets.SPLITS)}")
  for field in ("tune_crop", "tune_max_images", "test_crop", "test_max_images", "ood_crop",
                "ood_max_images", "closeups", "closeup_px", "tile"):
    least = 1 if field == "closeup_px" else 0
    value = ab[field]
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
      _refuse(f"ablation.{field}", value, f"need a whole number >= {least}")
  ood_dir = resolve_ood_dir(ab.ood_dir)
  if ood_dir and not Path(ood_dir).is_dir():
    _refuse("ablation.ood_dir", ab.ood_dir, "not a folder (give a folder of height maps, '' for "
            f"none, or {ablation.OOD_AUTO!r})")


def no_ood_reason(setting: str, default: Path = DEFAULT_OOD_DIR) -> str:
  """Why config.ablation.ood_dir = `setting` gives no out-of-domain set, for the report ('' if it
  gives one, or is '' itself: the recipe says so)."""
  if setting == ablation.OOD_AUTO and not default.is_dir():
    return (f"{os.path.relpath(default, REPO)} does not exist (config.ablation.ood_dir = "
            f"{ablation.OOD_AUTO!r} tests on it when it is there; --config.ablation.ood_dir=DIR "
            "names another folder of height maps)")
  return ""


def run(config, workdir: str | Path) -> dict:
  """Makes the dataset if needed (data_gen), resolves ood_dir, runs the ablation."""
  workdir = Path(workdir).absolute()
  check_config(config)
  dataset_dir = ensure.ensure_dataset(config, workdir / "dataset")
  config = config.copy_and_resolve_references()
  config.dataset_dir = str(dataset_dir)
  reason = no_ood_reason(config.ablation.ood_dir)
  config.ablation.ood_dir = resolve_ood_dir(config.ablation.ood_dir)
  return ablation.run_ablation(config, workdir, no_ood_reason=reason)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  results = run(_CONFIG.value, _WORKDIR.value)
  logging.info("Ablation done in %.1f min; report: %s", results["seconds"] / 60,
               results["report"])
  print(results["report_text"])


if __name__ == "__main__":
  errors.run(main, "experiments.ablate_losses")
