"""The models a restore can use: shipped names, model folders, the auto choice, refine tables.

Names of the weights shipped in ``gdc_jax/weights/<name>/`` (:data:`SHIPPED_MODELS`):
  * ``default``   8-bit rounding (experiments/configs/release.py);
  * ``jpeg``      decoded 8-bit JPEG (experiments/configs/jpeg_projected.py);
  * ``bitdepth``  rounding at 1..7 and 9..10 bits (experiments/configs/bits.py).
Each folder's README says how it was made and how well it does.

One resolver, :func:`model_dir`, takes a shipped name, a model directory or
a training workdir; :func:`load_model` loads it once per process. Importing
this module imports no JAX (the command line answers ``--help`` at once).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, NamedTuple

from gdc_jax.restoration import model_folder

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
SHIPPED_MODELS = ("default", "jpeg", "bitdepth")
AUTO = "auto"
MODEL_CHOICES = (AUTO,) + SHIPPED_MODELS
# Deepest data the shipped models restore: "bitdepth" gains at 10 bits but is below 12-bit
# input on the real maps (weights/bitdepth/README.md; the 8-bit model loses 2.5 / 5.4 dB
# against 10 / 12-bit input), so deeper data is written through unless another model is named.
MAX_MODEL_BITS = 10


class Model(NamedTuple):
  """A loaded model: the network's params, its architecture and the saved metadata."""
  params: Any
  config: Any  # gdc_jax.core.models.ModelConfig
  metadata: dict
  path: Path


def auto_model(bits: int = 8, jpeg: bool = False) -> str:
  """The shipped model that model="auto" picks: "jpeg" for a JPEG, "default" at 8 bits, else "bitdepth"."""
  if jpeg:
    return "jpeg"
  return "default" if int(bits) == 8 else "bitdepth"


def is_shipped(model: Any) -> bool:
  """Whether `model` names shipped weights (or "auto", which picks among them)."""
  return isinstance(model, str) and model in MODEL_CHOICES


def model_dir(name_or_path: str | os.PathLike) -> Path:
  """The model directory of shipped weights by name, or of a model directory / workdir by path.

  A pathlib.Path (any os.PathLike but str) is always a path, also when it
  spells a shipped name: Path("default") is the folder ./default. A str that
  is a shipped name (SHIPPED_MODELS) means those weights even where a folder
  of that name exists here; other strs are paths. So `gdc restore
  --checkpoint default` (which passes a Path) reads ./default, and
  `--model default` the shipped weights.

  Raises:
    FileNotFoundError: neither a shipped name nor an existing path.
    CheckpointError: a path with no model.json (here or in best_model/), or
      shipped weights missing from the installation.
  """
  if isinstance(name_or_path, str) and name_or_path in SHIPPED_MODELS:
    folder = WEIGHTS_DIR / name_or_path
    if not (folder / model_folder.MODEL_JSON).is_file():
      raise model_folder.CheckpointError(
          f"{folder}: the shipped weights {name_or_path!r} are not installed with gdc_jax; "
          f"{model_folder.TRAIN_HINT}")
    return folder
  path = Path(name_or_path)
  if not path.exists():
    if isinstance(name_or_path, str):
      raise FileNotFoundError(f"{name_or_path}: neither a shipped model "
                              f"({', '.join(SHIPPED_MODELS)}) nor an existing path")
    raise FileNotFoundError(f"{path}: no such model directory or training workdir")
  return model_folder.resolve_model_dir(path.resolve())


@functools.lru_cache(maxsize=8)
def _load_cached(folder: str) -> Model:
  from gdc_jax.restoration import checkpoint  # pylint: disable=g-import-not-at-top  (jax, orbax: start-up time)
  params, config, metadata = checkpoint.read_model(folder)
  return Model(params, config, metadata, Path(folder))


def load_model(name_or_path: str | os.PathLike | Model = "default") -> Model:
  """Loads shipped weights by name or a model directory / workdir by path (cached per folder).

  A Model passes through unchanged; a Path is always a path (model_dir).

  Raises:
    CheckpointError: an unknown name, a missing path, not a model directory, or unreadable.
  """
  if isinstance(name_or_path, Model):
    return name_or_path
  return _load_cached(str(model_dir(name_or_path)))


def resolve_refine(choice: str | float, model_path: str | os.PathLike, bits: int = 8) -> float:
  """λ of a refine choice: "auto" is the model's table (model_folder.table_refine_weight), "off" 0, else λ >= 0."""
  if choice == "auto":
    return model_folder.table_refine_weight(model_path, bits)
  if choice == "off":
    return 0.0
  try:
    weight = float(choice)
  except (TypeError, ValueError):
    weight = float("nan")
  if not weight >= 0.0:
    raise ValueError(f"refine must be 'auto', 'off' or a weight >= 0, got {choice!r}")
  return weight
