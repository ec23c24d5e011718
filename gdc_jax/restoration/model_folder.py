"""The layout of a model folder, readable without JAX: what `gdc --help` and the registry need.

A *model directory* holds
  * ``model.json``   the ModelConfig fields plus free-form metadata (loss,
    steps, metrics), read and written by :mod:`gdc_jax.restoration.checkpoint`;
  * ``params/``      the Flax params pytree (orbax ``StandardCheckpointer``);
  * ``refine.json``  optional: λ of the cell refinement per bit depth
    (``{"weights": {"4": λ, ...}}``, tuned on val by experiments.tune_refine).
A training workdir holds its best model in ``<workdir>/best_model``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from gdc_jax import errors

MODEL_JSON = "model.json"
PARAMS_DIR = "params"
BEST_MODEL_DIR = "best_model"
REFINE_JSON = "refine.json"
TRAIN_HINT = ("train one with `python -m experiments.train --config experiments/configs/tiny.py "
              "--workdir runs/tiny` and pass that workdir")


class CheckpointError(errors.UserError, ValueError):
  """A checkpoint that is missing, unreadable or of another architecture."""


def resolve_model_dir(path: str | os.PathLike) -> Path:
  """The model directory at `path` or at `path`/best_model (absolute)."""
  path = Path(path).absolute()
  for candidate in (path, path / BEST_MODEL_DIR):
    if (candidate / MODEL_JSON).is_file():
      return candidate
  raise CheckpointError(
      f"{path}: not a gdc_jax model directory (no {MODEL_JSON} here or in {BEST_MODEL_DIR}/); "
      f"{TRAIN_HINT}")


def table_refine_weight(model_path: str | os.PathLike, bits: int = 8) -> float:
  """λ of the cell refinement for `bits`-bit input with the model in `model_path` (0: none).

  From <model_path>/refine.json (REFINE_JSON); a model without one, or a
  depth it has no entry for, is not refined.
  """
  path = Path(model_path) / REFINE_JSON
  if not path.is_file():
    return 0.0
  try:
    weights = json.loads(path.read_text())["weights"]
    return float(weights.get(str(int(bits)), 0.0))
  except (ValueError, KeyError, TypeError, AttributeError) as err:
    raise CheckpointError(f"{path}: not a refinement table ({err})") from None
