"""Training GDCNet: train state, pure train/eval steps, and the training loop.

The paper trains Φ with Adam (β1 = 0.9, β2 = 0.999, ε = 1e-8) and stops early
on the validation set. One step on a batch of patches (h_g, h_o, mask):

    Φ = model(params, h_g)                                  [B, P, P, 1]
    L = loss(Φ, h_g, h_o, mask) + λ_h · height_loss(Φ, h_g, h_o, mask)
    params, opt_state = adam(∇L, opt_state, params)

with loss one of 'normal' (Eq. 4), 'height' (Eq. 5), 'laplacian' (Eq. 6) or
'gradient' (Eq. 7) and λ_h = ``config.height_weight`` (default 0). A loss
warm-up (``config.warmup_loss``, e.g. 'gradient', for the first
``config.warmup_loss_steps`` steps, λ_h included) trains from scratch with a
loss that learns fast before the paper's normal loss takes over: a second
jitted step, the same optimizer state (issue 26; the bounded normal loss
from scratch at lr 1e-3 saturates tanh, the gradient loss learns fastest). The normal
loss is blind to a constant offset of Φ (normals see only differences), so the
offset can drift until 0.5·tanh saturates; a small λ_h pins it. Every step
logs the saturated fraction (|Φ| > ``config.saturation_threshold``) and the
mean of Φ over the relief to show the drift.

Data parallelism: a 1-D mesh over all devices (axis 'data'); batches are
sharded along their first axis, the train state is replicated, and XLA adds
the gradient all-reduce. The same code runs on one CPU, several GPUs and
several hosts (``config.distributed``: the main calls
``jax.distributed.initialize()``; each process reads its slice of every
global batch).

The run trains on the dataset at ``config.dataset_dir`` (the mains make one
with data_gen when the config leaves it empty: data_gen/ensure.py).

Before anything in the workdir changes, the config is checked
(:func:`check_config`: impossible values; :func:`check_dataset`: a patch
larger than the images, unreadable files; :func:`check_resume`: a different
architecture or dataset than the run already there is refused, a changed
schedule is a warning), and the newest readable checkpoint is restored
(gdc_jax.training.run_state). Only then is config.json written, and metrics.jsonl
loses the rows after the restored step (a killed run wrote them; they are
redone).

Workdir layout (:func:`train_and_evaluate`):
  config.json          the config of the run
  checkpoints/latest/  orbax CheckpointManager: train state + progress (resume; gdc_jax.training.run_state)
  checkpoints/best/    the same at the best validation
  best_model/          gdc_jax.restoration.checkpoint.save_model export of the best params
  tensorboard/         TensorBoard event files (train/*, val/*)
  metrics.jsonl        one JSON object per log or validation
  results.json         the return value of train_and_evaluate
  .gdc_jax.lock        while a run holds the workdir (gdc_jax.files.locks: a second run is refused)
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
from pathlib import Path
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import orbax.checkpoint as ocp
from flax import struct
from jax.sharding import NamedSharding, PartitionSpec as P

from gdc_jax.restoration import checkpoint
from gdc_jax.restoration import registry
from gdc_jax.restoration import model_folder
from gdc_jax.core import compile_options
from gdc_jax.files import datasets
from gdc_jax.training import data
from gdc_jax.training import early_stopping
from gdc_jax import errors
from gdc_jax.files import atomic
from gdc_jax.files import formats
from gdc_jax.files import pictures
from gdc_jax.files import locks
from gdc_jax.core import jpeg
from gdc_jax.core import losses
from gdc_jax.core import metrics as metrics_lib
from gdc_jax.core import models
from gdc_jax.training import run_state
from gdc_jax.training import train_log

DATA_AXIS = "data"
CONFIG_JSON = "config.json"
RESULTS_JSON = "results.json"
SCHEDULES = ("constant", "cosine", "step")


class TrainState(struct.PyTreeNode):
  """Everything that changes during training, as one pytree.

  Attributes:
    step: number of optimizer steps taken, int32 scalar.
    params: the model's 'params' collection.
    opt_state: the optax optimizer state.
    rng: a typed PRNG key; GDCNet has no stochastic layer, but the key is
      carried (and checkpointed) so one can be added without changing the
      state, using ``jax.random.fold_in(rng, step)``.
  """

  step: jax.Array
  params: Any
  opt_state: Any
  rng: jax.Array


# ----------------------------------------------------------------------------
# Pieces built from the config


def make_schedule(config) -> optax.Schedule:
  """Learning rate per step: 'constant', 'cosine' (warm-up then cosine) or 'step'.

    constant: lr
    cosine:   linear 0 → lr over warmup_steps, then cosine to lr·final_lr_fraction at `steps`
    step:     linear warm-up, then lr · decay_rate^⌊(t − warmup)/decay_steps⌋
  """
  lr, warmup = float(config.lr), int(config.warmup_steps)
  name = config.schedule
  if name == "constant":
    return optax.constant_schedule(lr)
  if name == "cosine":
    return optax.warmup_cosine_decay_schedule(
        0.0, lr, warmup_steps=warmup, decay_steps=max(int(config.steps), warmup + 1),
        end_value=lr * float(config.final_lr_fraction))
  if name == "step":
    decay = optax.exponential_decay(lr, transition_steps=int(config.decay_steps),
                                    decay_rate=float(config.decay_rate), staircase=True)
    if not warmup:
      return decay
    return optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), decay], [warmup])
  raise errors.ConfigError(f"config.schedule = {name!r}: use one of {SCHEDULES}")


def make_optimizer(config) -> optax.GradientTransformation:
  """Adam with the config's β1, β2, ε (the paper's 0.9, 0.999, 1e-8) and schedule."""
  adam = optax.adam(make_schedule(config), b1=config.adam_b1, b2=config.adam_b2,
                    eps=config.adam_eps)
  if config.grad_clip:
    return optax.chain(optax.clip_by_global_norm(config.grad_clip), adam)
  return adam


def make_loss_fn(spec: str, height_weight: float = 0.0) -> losses.LossFn:
  """loss(Φ, h_g, h_o, mask) = Σ w_i · L_i of the spec + height_weight · L_height (Eq. 4–7).

  `spec` is a loss name or a weighted sum such as 'normal+0.01*laplacian'
  (losses.parse_loss_spec); height_weight is the older way to add the height term.
  """
  terms = losses.parse_loss_spec(spec)
  if height_weight and spec != "height":
    terms = terms + ((float(height_weight), "height"),)
  return losses.weighted_loss(terms)


def create_train_state(rng: jax.Array, model: nn.Module, optimizer: optax.GradientTransformation,
                       patch: int = 32) -> TrainState:
  """Initial state: params from `rng`, optimizer state, step 0."""
  params_rng, state_rng = jax.random.split(rng)
  params = models.init_params(model, params_rng, patch=patch)
  return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                    opt_state=optimizer.init(params), rng=state_rng)


def residual_stats(residual, mask, saturation_threshold: float) -> dict[str, jax.Array]:
  """Mean Φ and the fraction with |Φ| > threshold, over the relief (mask) pixels."""
  weight = mask.astype(jnp.float32)
  count = jnp.maximum(jnp.sum(weight), 1.0)
  return {
      "residual_mean": jnp.sum(residual * weight) / count,
      "saturated_fraction": jnp.sum((jnp.abs(residual) > saturation_threshold) * weight) / count,
  }


# ----------------------------------------------------------------------------
# Checks before a run touches its workdir


def _require(ok: bool, field: str, value: Any, need: str) -> None:
  if not ok:
    raise errors.ConfigError(f"config.{field} = {value!r}: {need}")


def _finite(value) -> bool:
  return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_config(config) -> None:
  """Refuses impossible training configs, naming the field (errors.ConfigError).

  Integers ≥ 1: batch, patch, steps, eval_every, log_every, eval_batch,
  keep_checkpoints; warmup_steps in [0, steps] (the 'constant' schedule has
  no warm-up: any count ≥ 0); lr finite and > 0; the
  schedule, loss spec, early-stopping metric and model fields must be known.
  """
  for field in ("batch", "patch", "steps", "eval_every", "log_every", "eval_batch",
                "keep_checkpoints"):
    value = config[field]
    _require(isinstance(value, int) and value >= 1, field, value, "need a whole number >= 1")
  for field in ("eval_crop", "eval_max_images", "patience", "image_cache", "data_threads"):
    _require(isinstance(config[field], int) and config[field] >= 0, field, config[field],
             "need a whole number >= 0")
  _require(isinstance(config.warmup_steps, int) and config.warmup_steps >= 0 and
           (config.schedule == "constant" or config.warmup_steps <= config.steps),
           "warmup_steps", config.warmup_steps, f"need 0 <= warmup_steps <= steps = {config.steps}")
  _require(_finite(config.lr) and config.lr > 0, "lr", config.lr, "need a finite number > 0")
  warmup_loss_steps = config.get("warmup_loss_steps", 0)
  _require(isinstance(warmup_loss_steps, int) and warmup_loss_steps >= 0, "warmup_loss_steps",
           warmup_loss_steps, "need a whole number >= 0")
  for field in ("height_weight", "grad_clip", "final_lr_fraction", "min_delta", "adam_eps",
                "height_offset_max"):
    _require(_finite(config[field]) and config[field] >= 0, field, config[field],
             "need a finite number >= 0")
  for field in ("adam_b1", "adam_b2", "mask_fraction"):
    _require(_finite(config[field]) and 0 <= config[field] <= 1, field, config[field],
             "need a number in [0, 1]")
  # A scale above 1 steepens slopes; make_patch lowers it per patch to stay within 0..255.
  _require(_finite(config.height_scale_min) and _finite(config.height_scale_max) and
           0 < config.height_scale_min <= config.height_scale_max,
           "height_scale_min", config.height_scale_min,
           f"need 0 < height_scale_min <= height_scale_max = {config.height_scale_max}")
  _require(config.schedule in SCHEDULES, "schedule", config.schedule, f"use one of {SCHEDULES}")
  if config.schedule == "step":
    _require(isinstance(config.decay_steps, int) and config.decay_steps >= 1, "decay_steps",
             config.decay_steps, "need a whole number >= 1")
  _require(config.early_stopping_metric in early_stopping.METRIC_MODES, "early_stopping_metric",
           config.early_stopping_metric, f"use one of {sorted(early_stopping.METRIC_MODES)}")
  try:
    losses.parse_loss_spec(config.loss)
    if config.get("warmup_loss", ""):
      losses.parse_loss_spec(config.warmup_loss)
    models.ModelConfig.from_config(config)
  except ValueError as e:
    raise errors.ConfigError(f"config: {e}") from e


def check_dataset(config, manifest: datasets.Manifest) -> None:
  """Refuses a dataset the run could not train on, naming the file (before the workdir changes).

  config.patch must fit the images: the manifest's resolution (the largest
  side of a combined dataset) and each training sample's own side, read
  from its mask's header (read_sample holds the mask to the height map's
  shape). Every training height map's EXR header must read, and the first
  training image must decode (from the packed form when there is one,
  data.open_source); the validation images are decoded by data.eval_set.
  The pixels of the other training images are read as training draws them.

  Raises:
    errors.ConfigError: config.patch larger than a training image.
    datasets.DatasetError: no training sample; gdc_jax.files.atomic.FormatError:
      an unreadable file (named).
  """
  listed = manifest.root / datasets.MANIFEST
  _require(config.patch <= manifest.resolution, "patch", config.patch,
           f"larger than the images of {listed} (resolution {manifest.resolution})")
  samples = manifest.split("train")
  if not samples:
    raise datasets.DatasetError(f"{listed}: no sample has split 'train'")
  for sample in samples:
    formats.height_record(sample.height)  # reads the EXR header: FormatError if unreadable
    header = pictures.image_header(sample.mask)
    _require(config.patch <= min(header.height, header.width), "patch", config.patch,
             f"larger than the training sample {sample.id} ({header.width}x{header.height}, "
             f"{sample.mask})")
  data.open_source(manifest, samples[:1])[0]  # pylint: disable=expression-not-assigned


# Fields that make a checkpoint unusable when changed (the train state's
# shapes or what it was trained on); a resume with other values is refused.
RUN_IDENTITY = ("dataset_dir",) + tuple(f.name for f in dataclasses.fields(models.ModelConfig))
SCHEDULE_FIELDS = ("steps", "schedule", "lr", "warmup_steps", "final_lr_fraction", "decay_steps",
                   "decay_rate")


def _changes(before: dict, after: dict, fields) -> list[str]:
  return [f"{k} {before.get(k)!r} → {after.get(k)!r}" for k in fields
          if json.dumps(before.get(k)) != json.dumps(after.get(k))]


def check_resume(config, workdir: Path) -> None:
  """Compares config with <workdir>/config.json of an earlier run (when there is one).

  A changed dataset_dir, architecture or width (RUN_IDENTITY), or grad_clip
  switched on or off (another optimizer state), is a ConfigError naming the
  fields, raised before anything is written. A changed schedule
  (SCHEDULE_FIELDS) or any other field is logged as a warning that says
  what changes from the resumed step on.
  """
  path = workdir / CONFIG_JSON
  if not path.is_file():
    return
  before, after = formats.read_json(path), json.loads(json.dumps(_to_dict(config)))
  if not isinstance(before, dict):
    raise atomic.FormatError(f"{path}: not a JSON object")
  for record in (before, after):  # one folder however it is spelled
    if record.get("dataset_dir"):
      record["dataset_dir"] = os.path.realpath(record["dataset_dir"])
  wrong = _changes(before, after, RUN_IDENTITY)
  if bool(before.get("grad_clip")) != bool(after.get("grad_clip")):
    wrong.append(f"grad_clip {before.get('grad_clip')!r} → {after.get('grad_clip')!r} (another "
                 "optimizer state)")
  if wrong:
    raise errors.ConfigError(
        f"{path}: this workdir holds a run with another config ({'; '.join(wrong)}); its "
        "checkpoints cannot be resumed with it. Use a new --workdir, or the earlier values")
  schedule = _changes(before, after, SCHEDULE_FIELDS)
  if schedule:
    logging.warning("%s: resuming with a changed schedule (%s): from the resumed step on, the "
                    "learning rate follows the new schedule over the new step count",
                    workdir, "; ".join(schedule))
  others = sorted((set(before) | set(after)) - set(SCHEDULE_FIELDS) - set(RUN_IDENTITY)
                  - {"grad_clip"})
  generate = _changes(before, after, [k for k in others if k.startswith("generate_")])
  if generate:
    logging.warning("%s: changed %s; the run keeps training on its dataset %s, made before",
                    workdir, "; ".join(generate), after.get("dataset_dir"))
  rest = _changes(before, after, [k for k in others if not k.startswith("generate_")])
  if rest:
    logging.warning("%s: resuming with changed fields (%s); they apply from the resumed step on",
                    workdir, "; ".join(rest))


# ----------------------------------------------------------------------------
# Steps (pure; the caller jits them)


def train_step(state: TrainState, batch: dict, *, model: nn.Module,
               optimizer: optax.GradientTransformation, loss_fn: losses.LossFn,
               saturation_threshold: float) -> tuple[TrainState, dict]:
  """One Adam step on a batch; returns the new state and scalar metrics.

  Args:
    state: the current TrainState.
    batch: 'gray', 'truth', 'mask' of [B, P, P, 1] float32; with 'jpeg_table'
      [B, 8, 8] (JPEG patches, config.jpeg_projection) the loss is of the
      restored patch projected onto its JPEG's coefficient cells, as restore
      does (gdc_jax.core.jpeg.project_coefficients_jax).
    model, optimizer, loss_fn, saturation_threshold: static pieces (bind them
      with functools.partial before jax.jit).

  Returns:
    (state with step + 1, {'loss', 'grad_norm', 'residual_mean',
    'saturated_fraction'}) — the metrics are of the params before the step.
  """
  gray, truth, mask = batch["gray"], batch["truth"], batch["mask"]

  def objective(params):
    residual = model.apply({"params": params}, gray)
    scored = residual
    if "jpeg_table" in batch:
      scored = jpeg.project_coefficients_jax(gray + residual, gray, batch["jpeg_table"]) - gray
    return loss_fn(scored, gray, truth, mask), residual

  (loss, residual), grads = jax.value_and_grad(objective, has_aux=True)(state.params)
  updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  step_metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads),
                  **residual_stats(residual, mask, saturation_threshold)}
  return state.replace(step=state.step + 1, params=params, opt_state=opt_state), step_metrics


def eval_step(params, batch: dict, *, model: nn.Module, loss_fn: losses.LossFn) -> dict:
  """Residuals and per-image losses of a validation batch.

  Returns:
    'residual': Φ [B, H, W, 1]; 'loss': [B], the loss of each image alone.
  """
  residual = model.apply({"params": params}, batch["gray"])
  per_image = jax.vmap(lambda r, g, t, m: loss_fn(r[None], g[None], t[None], m[None]))
  return {"residual": residual,
          "loss": per_image(residual, batch["gray"], batch["truth"], batch["mask"])}


# ----------------------------------------------------------------------------
# Sharding


def make_mesh(devices=None) -> jax.sharding.Mesh:
  """A 1-D mesh ('data',) over `devices` (default: all devices of all processes).

  Auto axis types: XLA propagates the batch sharding through the model
  (big_vision style) rather than requiring it in the types.
  """
  devices = jax.devices() if devices is None else list(devices)
  return jax.make_mesh((len(devices),), (DATA_AXIS,), axis_types=(jax.sharding.AxisType.Auto,),
                       devices=devices)


def shard_local_batch(batch: dict, sharding: NamedSharding) -> dict:
  """This process's rows of a global batch → global arrays sharded along 'data'."""
  return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, x), batch)


def shard_full_batch(batch: dict, sharding: NamedSharding) -> dict:
  """A batch every process holds in full → global arrays sharded along 'data'."""
  return jax.tree.map(
      lambda x: jax.make_array_from_callback(x.shape, sharding, lambda index: x[index]), batch)


def jit_train_step(config, model, optimizer, mesh, loss: str | None = None):
  """train_step jitted with the config's loss (or `loss`), sharded over `mesh`, state donated."""
  replicated = NamedSharding(mesh, P())
  step = functools.partial(
      train_step, model=model, optimizer=optimizer,
      loss_fn=make_loss_fn(loss or config.loss, config.height_weight),
      saturation_threshold=config.saturation_threshold)
  return compile_options.jit(step, in_shardings=(replicated, NamedSharding(mesh, P(DATA_AXIS))),
                             out_shardings=(replicated, replicated), donate_argnums=0)


def jit_eval_step(config, model, mesh):
  """eval_step jitted with the config's loss; outputs replicated (every host gets all)."""
  step = functools.partial(eval_step, model=model,
                           loss_fn=make_loss_fn(config.loss, config.height_weight))
  replicated = NamedSharding(mesh, P())
  return compile_options.jit(step, in_shardings=(replicated, NamedSharding(mesh, P(DATA_AXIS))),
                             out_shardings=replicated)


# ----------------------------------------------------------------------------
# Evaluation


def evaluate(params, eval_data: dict, eval_fn: Callable, batch_size: int,
             sharding: NamedSharding, saturation_threshold: float) -> dict[str, float]:
  """Validation metrics of `params` on a fixed set (see data.eval_set).

  The set is cut into batches of `batch_size` images (the last one padded by
  repeating an image, not counted). Per image (gdc_jax.core.metrics.evaluate_pair,
  as in gdc_jax.evaluation): the loss, PSNR of ĥ = h_g + Φ and of the input
  h_g against h_o on the mask (peak 255) and the normal-angle errors of
  Eq. 8–9; aggregated over images by gdc_jax.core.metrics.aggregate, as the
  test reports are (means over images, max_deg included; an exact image's
  PSNR counts at metrics.PSNR_CEILING_DB).

  Returns:
    loss, psnr_db, psnr_gain_db (over the 8-bit input), capped_mean_deg,
    mean_deg, max_deg, bad_percent, residual_mean, saturated_fraction; None
    for a value that is not finite.
  """
  gray, truth, mask = eval_data["gray"], eval_data["truth"], eval_data["mask"]
  n = gray.shape[0]
  residuals, image_losses = [], []
  for start in range(0, n, batch_size):
    rows = np.minimum(np.arange(start, start + batch_size), n - 1)
    batch = shard_full_batch({"gray": gray[rows], "truth": truth[rows], "mask": mask[rows]},
                             sharding)
    out = jax.device_get(eval_fn(params, batch))
    keep = min(batch_size, n - start)
    residuals.append(out["residual"][:keep])
    image_losses.append(out["loss"][:keep])
  residual, image_loss = np.concatenate(residuals), np.concatenate(image_losses)
  per_image = []
  for i in range(n):
    valid = mask[i, ..., 0] > 0.5
    row = metrics_lib.evaluate_pair(gray[i, ..., 0] + residual[i, ..., 0], truth[i, ..., 0], valid)
    row["psnr_input_db"] = metrics_lib.psnr(gray[i, ..., 0], truth[i, ..., 0], valid)
    row["loss"] = float(image_loss[i])
    per_image.append(row)
  val = metrics_lib.aggregate(per_image)
  psnr_input = val.pop("psnr_input_db")
  relief = mask > 0.5  # Host-side numpy: no extra device programs to compile.
  stats = {"residual_mean": residual[relief].mean() if relief.any() else 0.0,
           "saturated_fraction": (np.abs(residual[relief]) > saturation_threshold).mean()
                                 if relief.any() else 0.0}
  return {
      **val,
      "psnr_gain_db": (None if val["psnr_db"] is None or psnr_input is None
                       else val["psnr_db"] - psnr_input),
      **{k: metrics_lib.finite_or_none(v) for k, v in stats.items()},
  }


# ----------------------------------------------------------------------------
# The training loop


def init_train_state(config, model: nn.Module, optimizer: optax.GradientTransformation,
                     mesh: jax.sharding.Mesh) -> TrainState:
  """The initial TrainState from jax.random.key(config.seed), replicated over `mesh`."""
  init = jax.jit(functools.partial(create_train_state, model=model, optimizer=optimizer, patch=8),
                 out_shardings=NamedSharding(mesh, P()))
  return init(jax.random.key(config.seed))


def start_from_model(config, state: TrainState, optimizer: optax.GradientTransformation,
                     mesh: jax.sharding.Mesh) -> TrainState:
  """`state` with the params of config.init_from (fine-tuning), or unchanged when it is ''.

  config.init_from names shipped weights ('default') or a model directory /
  training workdir; its architecture must equal this config's (a
  CheckpointError otherwise), or with config.init_grow a smaller network of
  it (:func:`gdc_jax.core.models.grown`: fewer blocks), whose params fill
  the larger one's and whose missing blocks start as identity
  (:func:`gdc_jax.core.models.grow_params`). The optimizer state starts
  afresh at step 0; a resumed run's checkpoint replaces all of this.
  """
  if not config.init_from:
    return state
  path = registry.model_dir(config.init_from)
  want = models.ModelConfig.from_config(config)
  if config.get("init_grow", False):
    params, have, _ = checkpoint.read_model(path)
    if not models.grown(have, want):
      raise model_folder.CheckpointError(
          f"{path}: config.init_grow needs a network equal to {want} but for fewer blocks "
          f"(depth, decoder_depths), got {have}")
    params = models.grow_params(jax.device_get(state.params), params)
  else:
    params, _, _ = checkpoint.read_model(path, expect=want)
  replicated = NamedSharding(mesh, P())
  params = jax.device_put(params, replicated)
  opt_state = jax.jit(optimizer.init, out_shardings=replicated)(params)
  return state.replace(params=params, opt_state=opt_state)


def load_train_state(workdir: str | Path, config, which: str = "latest",
                     step: int | None = None) -> tuple[TrainState, dict]:
  """(TrainState, progress) of a run's 'latest' or 'best' checkpoint, on this host's devices.

  progress holds step, best_step, best_value, best_metrics, final_metrics,
  evals_without_improvement and stopped_early.
  """
  model = models.make_model(models.ModelConfig.from_config(config))
  optimizer = make_optimizer(config)
  template = init_train_state(config, model, optimizer, make_mesh())
  with ocp.CheckpointManager(Path(workdir).absolute() / "checkpoints" / which) as manager:
    return run_state.restore_checkpoint(manager, template, step)


def make_progress(step: int, stop: early_stopping.EarlyStoppingState, best_metrics: dict | None,
                  final_metrics: dict | None) -> dict:
  """The JSON progress saved with the train state (the early-stopping state flattened in)."""
  return {"step": step, "best_metrics": best_metrics, "final_metrics": final_metrics,
          **stop._asdict()}


def stopping_state(progress: dict) -> early_stopping.EarlyStoppingState:
  """The early-stopping state of a saved progress."""
  return early_stopping.EarlyStoppingState(
      **{k: progress[k] for k in early_stopping.EarlyStoppingState._fields})


def eval_batch_size(config, num_devices: int) -> int:
  """config.eval_batch rounded up to a multiple of the devices (config.batch must divide)."""
  if config.batch % num_devices:
    raise errors.ConfigError(f"config.batch = {config.batch} is not divisible by {num_devices} devices")
  return -(-config.eval_batch // num_devices) * num_devices


def export_best_model(workdir: Path, params, model_config: models.ModelConfig, config,
                      step: int, val: dict) -> None:
  """<workdir>/best_model: the inference-ready model of the best validation.

  Its metadata names the loss it was trained with: config.warmup_loss for a step inside
  the loss warm-up (every step before it used that loss), else config.loss.
  """
  warmup_loss = config.get("warmup_loss", "")
  in_warmup = bool(warmup_loss) and step <= config.get("warmup_loss_steps", 0)
  checkpoint.save_model(workdir / model_folder.BEST_MODEL_DIR, params, model_config,
                        metadata={"step": step, "loss": warmup_loss if in_warmup else config.loss,
                                  "height_weight": config.height_weight, "metrics": val})


def _to_dict(config) -> dict:
  return config.to_dict() if isinstance(config, ml_collections.ConfigDict) else dict(config)


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str) -> dict[str, Any]:
  """Trains GDCNet on config.dataset_dir with early stopping; resumes from checkpoints/latest.

  Args:
    config: see experiments/configs/default.py for the fields.
    workdir: run directory (layout in the module docstring).

  Returns:
    {'step': last step, 'best_step': step of the best validation,
     'stopped_early': bool, 'best': val metrics at best_step,
     'final': val metrics at the last validation, 'train': last logged
     train metrics, 'best_model': path of the exported model} — also
    written to <workdir>/results.json.

  Raises:
    train_log.NonFiniteError: a NaN/Inf loss or gradient; checkpoints/latest is left at
      the last good validation.
    errors.ConfigError: an impossible config, or one that does not fit the
      run already in `workdir` (check_config, check_resume); raised before
      anything in `workdir` is written.
    gdc_jax.files.locks.LockedError: another run holds `workdir` (names its
      pid and command); raised before anything in `workdir` is written.
    data.DatasetError: an empty config.dataset_dir, a missing or malformed dataset.
    model_folder.CheckpointError: no checkpoint in checkpoints/latest (or best) restores.
  """
  check_config(config)
  datasets.require_dataset_dir(config, "experiments.train")
  workdir = Path(workdir).absolute()
  check_resume(config, workdir)
  # One run per workdir: a second is refused (locks.LockedError) before it writes anything.
  # The processes of a multi-process run share the workdir: process 0 holds the lock for all.
  with locks.hold(workdir, "training") if jax.process_index() == 0 else contextlib.nullcontext():
    return _train_locked(config, workdir)


def _train_locked(config: ml_collections.ConfigDict, workdir: Path) -> dict[str, Any]:
  """The run of train_and_evaluate (checked, `workdir` locked)."""
  is_chief = jax.process_index() == 0
  stopper = early_stopping.from_config(config)
  manifest = datasets.load_manifest(config.dataset_dir)
  check_dataset(config, manifest)
  eval_data = data.eval_set(manifest, config.eval_split, config.eval_crop or None,
                            config.eval_max_images or None)

  mesh = make_mesh()
  eval_batch = eval_batch_size(config, mesh.devices.size)
  batch_sharding = NamedSharding(mesh, P(DATA_AXIS))
  model_config = models.ModelConfig.from_config(config)
  model = models.make_model(model_config)
  optimizer = make_optimizer(config)
  p_train_step = jit_train_step(config, model, optimizer, mesh)
  warmup_loss, warmup_loss_steps = config.get("warmup_loss", ""), config.get("warmup_loss_steps", 0)
  p_warmup_step = (jit_train_step(config, model, optimizer, mesh, warmup_loss)
                   if warmup_loss and warmup_loss_steps else p_train_step)
  p_eval_step = jit_eval_step(config, model, mesh)
  state = start_from_model(config, init_train_state(config, model, optimizer, mesh), optimizer,
                           mesh)

  with contextlib.ExitStack() as stack:
    workdir.mkdir(parents=True, exist_ok=True)
    ckpt = stack.enter_context(run_state.RunCheckpoints(workdir / "checkpoints",
                                                        config.keep_checkpoints))
    state, progress = (ckpt.restore_latest(state)
                       or (state, make_progress(0, stopper.init(), None, None)))
    step, stop = int(progress["step"]), stopping_state(progress)
    if is_chief:  # Only now is the run known to fit the workdir.
      for name in (CONFIG_JSON, train_log.METRICS_JSONL, RESULTS_JSON, model_folder.BEST_MODEL_DIR):
        atomic.remove_stale_temporaries(workdir / name, older_than_s=0)  # a killed run's
      formats.write_json(workdir / CONFIG_JSON, _to_dict(config))
    writer = stack.enter_context(train_log.MetricWriter(workdir, enabled=is_chief, start_step=step))
    done = step >= config.steps or stop.stopped_early
    if not done:
      batches = data.train_batches(manifest, config, start_step=step,
                                   process_index=jax.process_index(),
                                   process_count=jax.process_count())
      stack.callback(getattr(batches, "close", lambda: None))
    bar = train_log.progress_bar(config, step) if is_chief and not done else None
    log = stack.enter_context(train_log.TrainLog(writer, make_schedule(config),
                                       config.batch * config.patch**2, ckpt, bar))

    while not done:
      step_fn = p_warmup_step if step < warmup_loss_steps else p_train_step
      state, step_metrics = step_fn(state, shard_local_batch(next(batches), batch_sharding))
      step += 1
      log.add(step, step_metrics)
      is_eval = step % config.eval_every == 0 or step >= config.steps
      if step % config.log_every == 0 or is_eval:
        log.write(step)
      if not is_eval:
        continue
      val = evaluate(state.params, eval_data, p_eval_step, eval_batch, batch_sharding,
                     config.saturation_threshold)
      train_log.check_finite(step, {"loss": val["loss"]}, ckpt)
      writer.write(step, "val", val)
      log.report(train_log.validation_line(step, val))
      value = val[config.early_stopping_metric]  # None (not finite): counts as no improvement
      stop, improved = stopper.update(stop, step, math.nan if value is None else value)
      progress = make_progress(step, stop, val if improved else progress["best_metrics"], val)
      # Ctrl-C waits for the saves: orbax's writer threads would fail inside a removed folder.
      with run_state.interrupts_deferred():
        if improved:
          ckpt.save(run_state.BEST, step, state, progress)
          if is_chief:
            export_best_model(workdir, state.params, model_config, config, step, val)
        ckpt.save(run_state.LATEST, step, state, progress)
      if stop.stopped_early:
        log.report(f"Early stopping at step {step}: no improvement of val "
                   f"{config.early_stopping_metric} for {config.patience} evaluations (best "
                   f"{stop.best_value:.6g} at step {stop.best_step})")
      done = stop.stopped_early or step >= config.steps
      log.restart_clock()  # Train throughput excludes validation time.

  results = {"step": int(progress["step"]), "best_step": progress["best_step"],
             "stopped_early": bool(progress["stopped_early"]), "best": progress["best_metrics"],
             "final": progress["final_metrics"], "train": log.last,
             "best_model": str(workdir / model_folder.BEST_MODEL_DIR)}
  if is_chief:
    formats.write_json(workdir / RESULTS_JSON, results)
  return results
