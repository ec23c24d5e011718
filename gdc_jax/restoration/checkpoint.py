"""Saving and loading trained models for inference (params + architecture).

A *model directory* holds
  * ``model.json``  the :class:`gdc_jax.core.models.ModelConfig` fields plus
    free-form metadata (loss, steps, metrics), and
  * ``params/``     the Flax params pytree, written by orbax's
    ``StandardCheckpointer``.
Training run directories (``experiments/train.py --workdir``) export their
best model to ``<workdir>/best_model``; :func:`read_model` accepts either a
model directory or a workdir that has one.

Training state (optimizer, rng, data position) is checkpointed separately by
``gdc_jax.training.train`` with an orbax ``CheckpointManager``.
"""

from __future__ import annotations

import dataclasses
import errno
import math
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.core import models
from gdc_jax.restoration import model_folder



def save_model(path: str | os.PathLike, params, model_config: models.ModelConfig,
               metadata: dict[str, Any] | None = None) -> Path:
  """Writes params and architecture to `path` (replaced atomically if present).

  The architecture is recorded twice: in model.json, and in the params'
  own orbax metadata (SAVED_ARCHITECTURE_KEY), so that read_model refuses a
  model.json edited afterwards to a network whose shapes happen to fit
  (gdcnet → dilated). Only the calling process writes (in a multi-host run, call it from one
  process; the others do not take part).
  """
  path = Path(path).absolute()
  if not path.parent.is_dir():
    raise model_folder.CheckpointError(f"{path}: folder {path.parent} does not exist")
  with atomic.atomic_directory(path) as staging:
    try:
      checkpointer = ocp.StandardCheckpointer(multiprocessing_options=_this_process_only())
      try:
        checkpointer.save(staging / model_folder.PARAMS_DIR, jax.device_get(params),
                          custom_metadata={SAVED_ARCHITECTURE_KEY: model_config.to_dict()})
      finally:  # close() waits for orbax's writer threads, also when interrupted, so they
        checkpointer.close()  # are done before atomic_directory removes a failed staging folder
      formats.write_json(staging / model_folder.MODEL_JSON, {"model": model_config.to_dict(),
                                           "metadata": metadata or {}})
    except Exception as e:  # pylint: disable=broad-except  (orbax raises many kinds)
      raise _write_failed(path, e) from e
  return path


def _write_failed(path: Path, error: Exception) -> Exception:
  """The error of a failed model write, about `path` (not its staging folder): a full disk is
  OSError(ENOSPC) naming it (orbax reports one as a ValueError from tensorstore)."""
  text = str(error)
  if getattr(error, "errno", None) == errno.ENOSPC or "No space left on device" in text:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
  if isinstance(error, OSError) and error.errno is not None:
    return OSError(error.errno, error.strerror or os.strerror(error.errno), str(path))
  return model_folder.CheckpointError(f"{path}: cannot write the model ({type(error).__name__}: "
                         f"{' '.join(text.split())[:300]})")


def _this_process_only() -> ocp.options.MultiprocessingOptions:
  """Orbax options for a write by this process alone (multi-host runs export from process 0)."""
  me = jax.process_index()
  return ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})



# What each ModelConfig field annotation accepts from JSON (bool is not a number here).
_FIELD_KINDS = {
    "int": ("a whole number", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "float": ("a finite number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
              and math.isfinite(v)),
    "bool": ("true or false", lambda v: isinstance(v, bool)),
    "str": ("a string", lambda v: isinstance(v, str)),
    "tuple[int, ...]": ("a list of whole numbers", lambda v: isinstance(v, (list, tuple)) and all(
        isinstance(x, int) and not isinstance(x, bool) for x in v)),
}
# Ranges of the numeric fields, so that inference stays finite and meaningful in float32
# (gray levels). The residual bound c is 0.5 for rounding and jpeg.JPEG_RESIDUAL_BOUND = 8
# for decoded JPEG; 128, half the 8-bit range, is beyond any model of either. The input map
# (h − input_offset)·input_scale (127.5 and 1/32 in every shipped model) must not take
# levels near float32's limit.
MAX_RESIDUAL_BOUND = 128.0
MAX_INPUT_SCALE = 1e3
MAX_INPUT_OFFSET = 1e6
_FIELD_RANGES = {
    "residual_bound": (f"in (0, {MAX_RESIDUAL_BOUND:g}] gray levels",
                       lambda v: 0.0 < v <= MAX_RESIDUAL_BOUND),
    "input_scale": (f"nonzero and at most {MAX_INPUT_SCALE:g} in size",
                    lambda v: 0.0 < abs(v) <= MAX_INPUT_SCALE),
    "input_offset": (f"at most {MAX_INPUT_OFFSET:g} gray levels in size",
                     lambda v: abs(v) <= MAX_INPUT_OFFSET),
}


def load_model_config(path: str | os.PathLike) -> tuple[models.ModelConfig, dict]:
  """(ModelConfig, metadata) of a model directory, each field checked against its type.

  Raises:
    model_folder.CheckpointError: naming model.json and the field (missing record, unknown
      or wrongly typed field, NaN or Inf, a value out of _FIELD_RANGES or one ModelConfig
      refuses).
  """
  model_dir = model_folder.resolve_model_dir(path)
  json_path = model_dir / model_folder.MODEL_JSON
  try:
    record = formats.read_json(json_path)
  except atomic.FormatError as e:
    raise model_folder.CheckpointError(str(e)) from e
  if not isinstance(record, dict) or not isinstance(record.get("model"), dict):
    raise model_folder.CheckpointError(f"{json_path}: malformed model record (no \"model\" object)")
  metadata = record.get("metadata", {})
  if not isinstance(metadata, dict):
    raise model_folder.CheckpointError(f"{json_path}: field \"metadata\" must be an object, "
                          f"got {type(metadata).__name__}")
  fields = {f.name: str(f.type) for f in dataclasses.fields(models.ModelConfig)}
  for name, value in record["model"].items():
    if name not in fields:
      raise model_folder.CheckpointError(f"{json_path}: unknown field model.{name} (known: {', '.join(fields)})")
    kind = _FIELD_KINDS.get(fields[name])
    if kind is not None and not kind[1](value):
      raise model_folder.CheckpointError(f"{json_path}: field model.{name} must be {kind[0]}, got {value!r}")
    bounds = _FIELD_RANGES.get(name)
    if bounds is not None and not bounds[1](value):
      raise model_folder.CheckpointError(f"{json_path}: field model.{name} must be {bounds[0]}, "
                                         f"got {value!r}")
  try:
    return models.ModelConfig(**record["model"]), dict(metadata)
  except (TypeError, ValueError) as e:
    raise model_folder.CheckpointError(f"{json_path}: malformed model record ({e})") from e


def read_model(path: str | os.PathLike, expect: models.ModelConfig | None = None):
  """Returns (params, ModelConfig, metadata) of a saved model.

  The architecture in model.json is compared with the one the params were
  saved with (their orbax metadata; checkpoints written before it was
  recorded, as the first shipped ones, skip this), then the stored array
  shapes with those of a freshly initialized model of the recorded
  architecture, so params of another architecture, width or depth (or a
  tampered record) fail as a mismatch; params
  that fit but cannot be read (a file missing or truncated) or hold NaN/Inf
  fail as corrupt. Both are CheckpointErrors naming the folder.

  Args:
    path: a model directory or a training workdir with best_model/.
    expect: if given, the architecture the caller needs; a mismatch fails.
  """
  model_dir = model_folder.resolve_model_dir(path)
  config, metadata = load_model_config(model_dir)
  if expect is not None and expect != config:
    raise model_folder.CheckpointError(
        f"{model_dir}: checkpoint architecture {config} differs from the expected {expect}")
  model = models.make_model(config)
  abstract = jax.eval_shape(lambda: models.init_params(model, jax.random.key(0), patch=8))
  want = jax.tree_util.tree_map(lambda s: tuple(s.shape), abstract)
  params_dir = model_dir / model_folder.PARAMS_DIR
  checkpointer = ocp.StandardCheckpointer()
  try:
    try:
      stored = checkpointer.metadata(params_dir)
    except Exception as e:  # orbax raises many kinds for a missing or damaged folder
      raise _corrupt(params_dir, e) from e
    tree = stored if isinstance(stored, dict) else getattr(  # the array tree, by orbax version
        getattr(stored, "item_metadata", None), "tree", None)
    if not isinstance(tree, dict):
      raise _corrupt(params_dir, "no readable array metadata")
    _check_saved_architecture(model_dir, config, getattr(stored, "custom_metadata", None))
    got = jax.tree_util.tree_map(lambda m: tuple(getattr(m, "shape", ())), tree)
    if got != want:
      raise model_folder.CheckpointError(_mismatch(model_dir, config, got, want))
    try:
      params = checkpointer.restore(params_dir, abstract)
    except Exception as e:
      raise _corrupt(params_dir, e) from e
  finally:
    checkpointer.close()
  if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(params)):
    raise model_folder.CheckpointError(f"{params_dir}: params hold NaN or Inf values (a corrupt checkpoint?)")
  return params, config, metadata


# The key of the architecture (ModelConfig.to_dict()) in the params' orbax custom metadata.
SAVED_ARCHITECTURE_KEY = "gdc_jax_model"


def _check_saved_architecture(model_dir: Path, config: models.ModelConfig, custom) -> None:
  """Refuses a model.json whose architecture differs from the one params/ was saved with."""
  saved = (custom or {}).get(SAVED_ARCHITECTURE_KEY) if isinstance(custom, dict) else None
  if saved is None:  # written before the architecture was recorded with the params
    return
  params_dir = model_dir / model_folder.PARAMS_DIR
  try:
    saved_config = models.ModelConfig(**saved)
  except (TypeError, ValueError) as e:
    raise _corrupt(params_dir, f"unreadable architecture record ({e})") from e
  if saved_config == config:
    return
  saved_fields, fields = saved_config.to_dict(), config.to_dict()
  diffs = [f"model.{name} {_json_value(fields[name])} (saved: {_json_value(saved_fields[name])})"
           for name in fields if fields[name] != saved_fields[name]]
  raise model_folder.CheckpointError(
      f"{model_dir / model_folder.MODEL_JSON}: fields do not match the architecture "
      f"{model_folder.PARAMS_DIR}/ was saved with: {'; '.join(diffs)} (model.json edited after "
      "saving? put the saved values back)")


def _json_value(value) -> str:
  return repr(list(value) if isinstance(value, tuple) else value)


def _corrupt(params_dir: Path, error: Exception | str) -> model_folder.CheckpointError:
  why = error if isinstance(error, str) else f"{type(error).__name__}: {str(error)[:300]}"
  return model_folder.CheckpointError(f"{params_dir}: params are missing or corrupt (a file missing or "
                         f"truncated?): {why}")


def _mismatch(model_dir: Path, config: models.ModelConfig, got, want) -> str:
  is_shape = lambda x: isinstance(x, tuple)
  flat_got = dict(jax.tree_util.tree_leaves_with_path(got, is_leaf=is_shape))
  flat_want = jax.tree_util.tree_leaves_with_path(want, is_leaf=is_shape)
  diffs = [f"{jax.tree_util.keystr(k)}: {flat_got.get(k)} != {v}" for k, v in flat_want
           if flat_got.get(k) != v]
  return (f"{model_dir}: params do not fit the architecture in {model_folder.MODEL_JSON} (width {config.width}, "
          f"depth {config.depth}); first mismatch {diffs[0] if diffs else 'in tree structure'}")
