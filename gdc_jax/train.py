"""Training GDCNet: train state, pure train/eval steps, and the training loop.

The paper trains Φ with Adam (β1 = 0.9, β2 = 0.999, ε = 1e-8) and stops early
on the validation set. One step on a batch of patches (h_g, h_o, mask):

    Φ = model(params, h_g)                                  [B, P, P, 1]
    L = loss(Φ, h_g, h_o, mask) + λ_h · height_loss(Φ, h_g, h_o, mask)
    params, opt_state = adam(∇L, opt_state, params)

with loss one of 'normal' (Eq. 4), 'height' (Eq. 5), 'laplacian' (Eq. 6) or
'gradient' (Eq. 7) and λ_h = ``config.height_weight`` (default 0). The normal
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

Workdir layout (:func:`train_and_evaluate`):
  config.json          the config of the run
  dataset/             the procedural dataset, when config.dataset_dir is empty
  checkpoints/latest/  orbax CheckpointManager: train state + progress (resume)
  checkpoints/best/    the same at the best validation
  best_model/          gdc_jax.checkpoint.save_model export of the best params
  tensorboard/         TensorBoard event files (train/*, val/*)
  metrics.jsonl        one JSON object per log or validation
  results.json         the return value of train_and_evaluate
"""

from __future__ import annotations

import functools
import json
import logging
import math
import time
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

from gdc_jax import checkpoint
from gdc_jax import compile_options
from gdc_jax import data
from gdc_jax import io
from gdc_jax import losses
from gdc_jax import metrics as metrics_lib
from gdc_jax import models

DATA_AXIS = "data"
# Early-stopping metrics and whether lower or higher is better.
METRIC_MODES = {"loss": "min", "psnr_db": "max", "capped_mean_deg": "min", "mean_deg": "min"}


class NonFiniteError(FloatingPointError):
  """Training met a NaN or Inf loss or gradient and stopped.

  Nothing is saved after the bad step, so ``checkpoints/latest`` still holds
  the last good train state (``last_good_step``) and a rerun resumes from it.
  """

  def __init__(self, message: str, step: int, last_good_step: int | None):
    super().__init__(message)
    self.step = step
    self.last_good_step = last_good_step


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
  lr, warmup = float(config.lr), int(config.get("warmup_steps", 0))
  name = config.get("schedule", "constant")
  if name == "constant":
    return optax.constant_schedule(lr)
  if name == "cosine":
    return optax.warmup_cosine_decay_schedule(
        0.0, lr, warmup_steps=warmup, decay_steps=max(int(config.steps), warmup + 1),
        end_value=lr * float(config.get("final_lr_fraction", 0.0)))
  if name == "step":
    decay = optax.exponential_decay(lr, transition_steps=int(config.decay_steps),
                                    decay_rate=float(config.decay_rate), staircase=True)
    if not warmup:
      return decay
    return optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), decay], [warmup])
  raise ValueError(f"unknown config.schedule {name!r}; use 'constant', 'cosine' or 'step'")


def make_optimizer(config) -> optax.GradientTransformation:
  """Adam with the config's β1, β2, ε (the paper's 0.9, 0.999, 1e-8) and schedule."""
  adam = optax.adam(make_schedule(config), b1=config.adam_b1, b2=config.adam_b2,
                    eps=config.adam_eps)
  if config.get("grad_clip", 0.0):
    return optax.chain(optax.clip_by_global_norm(config.grad_clip), adam)
  return adam


def make_loss_fn(name: str, height_weight: float = 0.0) -> losses.LossFn:
  """loss(Φ, h_g, h_o, mask) = L_name + height_weight · L_height (Eq. 4–7)."""
  base = losses.get_loss(name)
  if not height_weight or name == "height":
    return base

  def combined(residual_pred, gray, truth, mask=None):
    return (base(residual_pred, gray, truth, mask)
            + height_weight * losses.height_loss(residual_pred, gray, truth, mask))

  combined.__name__ = f"{name}_plus_{height_weight:g}_height"
  return combined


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
# Steps (pure; the caller jits them)


def train_step(state: TrainState, batch: dict, *, model: nn.Module,
               optimizer: optax.GradientTransformation, loss_fn: losses.LossFn,
               saturation_threshold: float = 0.49) -> tuple[TrainState, dict]:
  """One Adam step on a batch; returns the new state and scalar metrics.

  Args:
    state: the current TrainState.
    batch: 'gray', 'truth', 'mask' of [B, P, P, 1] float32.
    model, optimizer, loss_fn, saturation_threshold: static pieces (bind them
      with functools.partial before jax.jit).

  Returns:
    (state with step + 1, {'loss', 'grad_norm', 'residual_mean',
    'saturated_fraction'}) — the metrics are of the params before the step.
  """
  gray, truth, mask = batch["gray"], batch["truth"], batch["mask"]

  def objective(params):
    residual = model.apply({"params": params}, gray)
    return loss_fn(residual, gray, truth, mask), residual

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


def jit_train_step(config, model, optimizer, mesh):
  """train_step jitted with the config's loss, sharded over `mesh`, state donated."""
  replicated = NamedSharding(mesh, P())
  step = functools.partial(
      train_step, model=model, optimizer=optimizer,
      loss_fn=make_loss_fn(config.loss, config.get("height_weight", 0.0)),
      saturation_threshold=config.get("saturation_threshold", 0.49))
  return compile_options.jit(step, in_shardings=(replicated, NamedSharding(mesh, P(DATA_AXIS))),
                             out_shardings=(replicated, replicated), donate_argnums=0)


def jit_eval_step(config, model, mesh):
  """eval_step jitted with the config's loss; outputs replicated (every host gets all)."""
  step = functools.partial(eval_step, model=model,
                           loss_fn=make_loss_fn(config.loss, config.get("height_weight", 0.0)))
  replicated = NamedSharding(mesh, P())
  return compile_options.jit(step, in_shardings=(replicated, NamedSharding(mesh, P(DATA_AXIS))),
                             out_shardings=replicated)


# ----------------------------------------------------------------------------
# Evaluation


def evaluate(params, eval_data: dict, eval_fn: Callable, batch_size: int,
             sharding: NamedSharding, saturation_threshold: float = 0.49) -> dict[str, float]:
  """Validation metrics of `params` on a fixed set (see data.eval_set).

  The set is cut into batches of `batch_size` images (the last one padded by
  repeating an image, not counted). Per image: the loss, PSNR of
  ĥ = h_g + Φ against h_o on the mask (peak 255) and the normal-angle errors
  of Eq. 8–9; reported as means over images (max_deg: the largest).

  Returns:
    loss, psnr_db, psnr_gain_db (over the 8-bit input), capped_mean_deg,
    mean_deg, max_deg, bad_percent, residual_mean, saturated_fraction.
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
  residual = np.concatenate(residuals)
  per_image = []
  for i in range(n):
    valid = mask[i, ..., 0] > 0.5
    restored = gray[i, ..., 0] + residual[i, ..., 0]
    row = {"psnr_db": metrics_lib.psnr(restored, truth[i, ..., 0], valid),
           "psnr_input_db": metrics_lib.psnr(gray[i, ..., 0], truth[i, ..., 0], valid)}
    row.update(metrics_lib.normal_errors(restored, truth[i, ..., 0], valid))
    per_image.append(row)
  mean = lambda key: float(np.mean([row[key] for row in per_image]))
  relief = mask > 0.5  # Host-side numpy: no extra device programs to compile.
  stats = {"residual_mean": residual[relief].mean() if relief.any() else 0.0,
           "saturated_fraction": (np.abs(residual[relief]) > saturation_threshold).mean()
                                 if relief.any() else 0.0}
  return {
      "loss": float(np.mean(np.concatenate(image_losses))),
      "psnr_db": mean("psnr_db"),
      "psnr_gain_db": mean("psnr_db") - mean("psnr_input_db"),
      "capped_mean_deg": mean("capped_mean_deg"),
      "mean_deg": mean("mean_deg"),
      "max_deg": float(max(row["max_deg"] for row in per_image)),
      "bad_percent": mean("bad_percent"),
      **{k: float(v) for k, v in stats.items()},
  }


# ----------------------------------------------------------------------------
# Logging


class MetricWriter:
  """TensorBoard scalars + a JSON-lines log, written by process 0 only."""

  def __init__(self, workdir: Path, enabled: bool = True):
    self.enabled = enabled
    self._tb = None
    self._jsonl = None
    if enabled:
      from tensorboardX import SummaryWriter  # pylint: disable=g-import-not-at-top

      self._tb = SummaryWriter(logdir=str(workdir / "tensorboard"))
      self._jsonl = open(workdir / "metrics.jsonl", "a", encoding="utf-8")

  def write(self, step: int, split: str, values: dict[str, float]) -> None:
    if not self.enabled:
      return
    for key, value in values.items():
      self._tb.add_scalar(f"{split}/{key}", value, step)
    self._jsonl.write(json.dumps({"step": step, "split": split, **values}, sort_keys=True) + "\n")
    self._jsonl.flush()

  def close(self) -> None:
    if self.enabled:
      self._tb.close()
      self._jsonl.close()


# ----------------------------------------------------------------------------
# The training loop


def ensure_dataset(config, workdir: Path) -> Path:
  """config.dataset_dir, or a procedural dataset made once in <workdir>/dataset."""
  if config.get("dataset_dir"):
    return Path(config.dataset_dir)
  target = workdir / "dataset"
  if (target / data.MANIFEST).is_file():
    return target
  if jax.process_index() == 0:
    try:
      from data_gen import dataset as data_gen_dataset  # pylint: disable=g-import-not-at-top
    except ImportError as e:
      raise data.DatasetError(
          "config.dataset_dir is empty and data_gen cannot make a procedural dataset "
          f"({e}); make one with data_gen and pass --config.dataset_dir=PATH") from e
    gen_config = data_gen_dataset.GenConfig.from_preset(
        "defaults", num_scenes=int(config.generate_scenes), views=int(config.generate_views),
        resolution=int(config.generate_resolution), seed=int(config.seed),
        test_scenes=int(config.get("generate_test_scenes", 0)))
    logging.info("Generating a procedural dataset in %s: %s", target, gen_config)
    data_gen_dataset.generate_dataset(gen_config, target,
                                      workers=int(config.get("generate_workers", 1)),
                                      progress=bool(config.get("progress_bar", True)))
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils  # pylint: disable=g-import-not-at-top

    multihost_utils.sync_global_devices("gdc_jax.dataset")
  return target


def init_train_state(config, model: nn.Module, optimizer: optax.GradientTransformation,
                     mesh: jax.sharding.Mesh) -> TrainState:
  """The initial TrainState from jax.random.key(config.seed), replicated over `mesh`."""
  init = jax.jit(functools.partial(create_train_state, model=model, optimizer=optimizer, patch=8),
                 out_shardings=NamedSharding(mesh, P()))
  return init(jax.random.key(config.seed))


def restore_checkpoint(manager: ocp.CheckpointManager, template: TrainState,
                       step: int | None = None) -> tuple[TrainState, dict]:
  """(state, progress) saved at `step` (default: the latest), laid out like `template`."""
  step = manager.latest_step() if step is None else step
  if step is None:
    raise checkpoint.CheckpointError(f"{manager.directory}: no checkpoint")
  abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
  restored = manager.restore(step, args=ocp.args.Composite(
      state=ocp.args.StandardRestore(abstract), progress=ocp.args.JsonRestore()))
  return restored["state"], restored["progress"]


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
    return restore_checkpoint(manager, template, step)


def _is_better(value: float, best: float | None, mode: str, min_delta: float) -> bool:
  if best is None:
    return math.isfinite(value)
  return value < best - min_delta if mode == "min" else value > best + min_delta


def _to_dict(config) -> dict:
  return config.to_dict() if isinstance(config, ml_collections.ConfigDict) else dict(config)


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str) -> dict[str, Any]:
  """Trains GDCNet with early stopping; resumes from <workdir>/checkpoints/latest.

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
    NonFiniteError: a NaN/Inf loss or gradient; checkpoints/latest is left at
      the last good validation.
    data.DatasetError: a missing or malformed dataset.
  """
  workdir = Path(workdir).absolute()
  workdir.mkdir(parents=True, exist_ok=True)
  is_chief = jax.process_index() == 0
  if config.early_stopping_metric not in METRIC_MODES:
    raise ValueError(f"config.early_stopping_metric {config.early_stopping_metric!r} is not one "
                     f"of {sorted(METRIC_MODES)}")
  mode = METRIC_MODES[config.early_stopping_metric]
  if is_chief:
    io.write_json(workdir / "config.json", _to_dict(config))

  # Data.
  manifest = data.load_manifest(ensure_dataset(config, workdir))
  eval_data = data.eval_set(manifest, config.eval_split, config.eval_crop or None,
                            config.eval_max_images or None)

  # Model, optimizer, sharding.
  mesh = make_mesh()
  num_devices = mesh.devices.size
  if config.batch % num_devices:
    raise ValueError(f"config.batch = {config.batch} is not divisible by {num_devices} devices")
  eval_batch = -(-config.eval_batch // num_devices) * num_devices
  batch_sharding = NamedSharding(mesh, P(DATA_AXIS))
  model_config = models.ModelConfig.from_config(config)
  model = models.make_model(model_config)
  optimizer = make_optimizer(config)
  schedule = make_schedule(config)
  state = init_train_state(config, model, optimizer, mesh)
  p_train_step = jit_train_step(config, model, optimizer, mesh)
  p_eval_step = jit_eval_step(config, model, mesh)

  # Checkpoints: resume from the latest if there is one.
  options = lambda keep: ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
  latest = ocp.CheckpointManager(workdir / "checkpoints" / "latest",
                                 options=options(int(config.get("keep_checkpoints", 1))))
  best_manager = ocp.CheckpointManager(workdir / "checkpoints" / "best", options=options(1))
  progress = {"step": 0, "best_value": None, "best_step": None, "best_metrics": None,
              "final_metrics": None, "evals_without_improvement": 0, "stopped_early": False}
  if latest.latest_step() is not None:
    state, progress = restore_checkpoint(latest, state)
    logging.info("Resumed from step %d in %s", progress["step"], latest.directory)
  start_step = int(progress["step"])

  def save(manager, step):
    manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                               progress=ocp.args.JsonSave(progress)))

  writer = MetricWriter(workdir, enabled=is_chief)
  pixels_per_step = config.batch * config.patch**2
  train_log: dict[str, float] = {}
  done = start_step >= config.steps or progress["stopped_early"]
  batches = None if done else data.train_batches(
      manifest, config, start_step=start_step, process_index=jax.process_index(),
      process_count=jax.process_count())
  bar = None
  if is_chief and not done and config.get("progress_bar", True):
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top

    bar = tqdm(total=config.steps, initial=start_step, desc="train", unit="step",
               dynamic_ncols=True)

  def check(step, values):
    bad = [k for k in ("loss", "grad_norm") if not math.isfinite(values[k])]
    if bad:
      latest.wait_until_finished()
      good = latest.latest_step()
      raise NonFiniteError(
          f"non-finite {' and '.join(bad)} ({', '.join(f'{k}={values[k]}' for k in bad)}) at "
          f"step {step}; stopped without saving. The last good train state is step {good} in "
          f"{latest.directory}; lower config.lr, set config.grad_clip, or check the data "
          "batch at that step.", step=step, last_good_step=good)

  window: list[dict] = []
  window_start = time.perf_counter()
  pending = None  # (step, metrics on device): read one step late to keep the device busy.
  step = start_step
  try:
    while not done:
      batch = shard_local_batch(next(batches), batch_sharding)
      state, step_metrics = p_train_step(state, batch)
      step += 1
      if pending is not None:
        window.append(jax.device_get(pending[1]))
        check(pending[0], window[-1])
      pending = (step, step_metrics)
      if bar is not None:
        bar.update(1)
      is_eval = step % config.eval_every == 0 or step >= config.steps
      if step % config.log_every == 0 or is_eval:
        window.append(jax.device_get(pending[1]))
        check(pending[0], window[-1])
        pending = None
        elapsed = time.perf_counter() - window_start
        train_log = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
        train_log["lr"] = float(schedule(step - 1))
        train_log["steps_per_second"] = len(window) / max(elapsed, 1e-9)
        train_log["pixels_per_second"] = train_log["steps_per_second"] * pixels_per_step
        writer.write(step, "train", train_log)
        if bar is not None:
          bar.set_postfix(loss=f"{train_log['loss']:.4g}",
                          step_s=f"{train_log['steps_per_second']:.3g}",
                          px_s=f"{train_log['pixels_per_second']:.3g}",
                          sat=f"{train_log['saturated_fraction']:.3f}")
        window, window_start = [], time.perf_counter()
      if not is_eval:
        continue

      val = evaluate(state.params, eval_data, p_eval_step, eval_batch, batch_sharding,
                     config.get("saturation_threshold", 0.49))
      if not math.isfinite(val["loss"]):
        check(step, {"loss": val["loss"], "grad_norm": 0.0})
      writer.write(step, "val", val)
      logging.info("step %d: val %s", step, ", ".join(f"{k}={v:.5g}" for k, v in val.items()))
      value = val[config.early_stopping_metric]
      progress.update(step=step, final_metrics=val)
      if _is_better(value, progress["best_value"], mode, config.min_delta):
        progress.update(best_value=value, best_step=step, best_metrics=val,
                        evals_without_improvement=0)
        save(best_manager, step)
        if is_chief:
          checkpoint.save_model(workdir / checkpoint.BEST_MODEL_DIR, state.params, model_config,
                                metadata={"step": step, "loss": config.loss,
                                          "height_weight": config.get("height_weight", 0.0),
                                          "metrics": val})
      else:
        progress["evals_without_improvement"] += 1
      if config.patience and progress["evals_without_improvement"] >= config.patience:
        progress["stopped_early"] = True
        logging.info("Early stopping at step %d: no improvement of val %s for %d evaluations "
                     "(best %.6g at step %d)", step, config.early_stopping_metric,
                     config.patience, progress["best_value"], progress["best_step"])
      save(latest, step)
      done = progress["stopped_early"] or step >= config.steps
      window_start = time.perf_counter()  # Train throughput excludes validation time.
  finally:
    if bar is not None:
      bar.close()
    if batches is not None and hasattr(batches, "close"):
      batches.close()
    latest.wait_until_finished()
    best_manager.wait_until_finished()
    latest.close()
    best_manager.close()
    writer.close()

  results = {
      "step": int(progress["step"]),
      "best_step": progress["best_step"],
      "stopped_early": bool(progress["stopped_early"]),
      "best": progress["best_metrics"],
      "final": progress["final_metrics"],
      "train": train_log,
      "best_model": str(workdir / checkpoint.BEST_MODEL_DIR),
  }
  if is_chief:
    io.write_json(workdir / "results.json", results)
  return results
