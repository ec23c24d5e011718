"""Saving and loading trained models for inference (params + architecture).

A *model directory* holds
  * ``model.json``  the :class:`gdc_jax.models.ModelConfig` fields plus
    free-form metadata (loss, steps, metrics), and
  * ``params/``     the Flax params pytree, written by orbax's
    ``StandardCheckpointer``.
Training run directories (``experiments/train.py --workdir``) export their
best model to ``<workdir>/best_model``; :func:`load_model` accepts either a
model directory or a workdir that has one.

Training state (optimizer, rng, data position) is checkpointed separately by
``gdc_jax.train`` with an orbax ``CheckpointManager``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from gdc_jax import io
from gdc_jax import models

MODEL_JSON = "model.json"
PARAMS_DIR = "params"
BEST_MODEL_DIR = "best_model"


class CheckpointError(ValueError):
  """A checkpoint that is missing, unreadable or of another architecture."""


def save_model(path: str | os.PathLike, params, model_config: models.ModelConfig,
               metadata: dict[str, Any] | None = None) -> Path:
  """Writes params and architecture to `path` (replaced atomically if present)."""
  path = Path(path).absolute()
  if not path.parent.is_dir():
    raise CheckpointError(f"{path}: folder {path.parent} does not exist")
  staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
  try:
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(staging / PARAMS_DIR, jax.device_get(params))
    checkpointer.wait_until_finished()
    checkpointer.close()
    record = {"model": model_config.to_dict(), "metadata": metadata or {}}
    io.write_json(staging / MODEL_JSON, record)
    if path.exists():
      old = path.with_name(f".{path.name}.old")
      shutil.rmtree(old, ignore_errors=True)
      os.replace(path, old)
      os.replace(staging, path)
      shutil.rmtree(old, ignore_errors=True)
    else:
      os.replace(staging, path)
  except BaseException:
    shutil.rmtree(staging, ignore_errors=True)
    raise
  return path


def resolve_model_dir(path: str | os.PathLike) -> Path:
  """The model directory at `path` or at `path`/best_model."""
  path = Path(path).absolute()
  for candidate in (path, path / BEST_MODEL_DIR):
    if (candidate / MODEL_JSON).is_file():
      return candidate
  raise CheckpointError(
      f"{path}: not a gdc_jax model directory (no {MODEL_JSON} here or in {BEST_MODEL_DIR}/); "
      "train one with `python -m experiments.train --config experiments/configs/tiny.py "
      "--workdir runs/tiny` and pass that workdir")


def load_model_config(path: str | os.PathLike) -> tuple[models.ModelConfig, dict]:
  """(ModelConfig, metadata) of a model directory."""
  model_dir = resolve_model_dir(path)
  record = io.read_json(model_dir / MODEL_JSON)
  try:
    return models.ModelConfig(**record["model"]), dict(record.get("metadata", {}))
  except (KeyError, TypeError) as e:
    raise CheckpointError(f"{model_dir / MODEL_JSON}: malformed model record ({e})") from e


def load_model(path: str | os.PathLike, expect: models.ModelConfig | None = None):
  """Returns (params, ModelConfig, metadata) of a saved model.

  The params are restored against the tree of a freshly initialized model of
  the recorded architecture, so a checkpoint whose arrays do not fit (another
  width/depth, or a tampered record) fails with a CheckpointError.

  Args:
    path: a model directory or a training workdir with best_model/.
    expect: if given, the architecture the caller needs; a mismatch fails.
  """
  model_dir = resolve_model_dir(path)
  config, metadata = load_model_config(model_dir)
  if expect is not None and expect != config:
    raise CheckpointError(
        f"{model_dir}: checkpoint architecture {config} differs from the expected {expect}")
  model = models.make_model(config)
  abstract = jax.eval_shape(lambda: models.init_params(model, jax.random.key(0), patch=8))
  checkpointer = ocp.StandardCheckpointer()
  try:
    params = checkpointer.restore(model_dir / PARAMS_DIR, abstract)
  except Exception as e:  # orbax raises ValueError/KeyError/FileNotFoundError.
    raise CheckpointError(
        f"{model_dir}: params do not match the architecture recorded in {MODEL_JSON} "
        f"(width {config.width}, depth {config.depth}): {type(e).__name__}: {str(e)[:300]}") from e
  finally:
    checkpointer.close()
  got = jax.tree_util.tree_map(np.shape, params)
  want = jax.tree_util.tree_map(lambda s: tuple(s.shape), abstract)
  if got != want:
    flat_got = dict(jax.tree_util.tree_leaves_with_path(got, is_leaf=lambda x: isinstance(x, tuple)))
    flat_want = jax.tree_util.tree_leaves_with_path(want, is_leaf=lambda x: isinstance(x, tuple))
    diffs = [f"{jax.tree_util.keystr(k)}: {flat_got.get(k)} != {v}" for k, v in flat_want
             if flat_got.get(k) != v]
    raise CheckpointError(
        f"{model_dir}: params do not fit the architecture in {MODEL_JSON} (width {config.width}, "
        f"depth {config.depth}); first mismatch {diffs[0] if diffs else 'in tree structure'}")
  return params, config, metadata
