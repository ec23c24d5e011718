"""Early stopping on a validation metric, as a pure init/update pair (like optax's transformations).

    state = stopper.init()
    state, improved = stopper.update(state, step, value)   # after each validation
    state.stopped_early                                     # stop training

A value improves on the best when it is finite and, for a metric to
minimize, value < best − min_delta (to maximize: value > best + min_delta).
After `patience` validations in a row without improvement the state says
stop (patience 0: never). The state is a NamedTuple of JSON numbers, saved
with the train state so a resumed run stops where an uninterrupted one would.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

# Early-stopping metrics (keys of gdc_jax.training.train.evaluate) and whether lower or higher is better.
METRIC_MODES = {"loss": "min", "psnr_db": "max", "capped_mean_deg": "min", "mean_deg": "min"}


class EarlyStoppingState(NamedTuple):
  """best_value and best_step of the best validation (None before the first finite one),
  evals_without_improvement since it, and whether to stop."""

  best_value: float | None = None
  best_step: int | None = None
  evals_without_improvement: int = 0
  stopped_early: bool = False


class EarlyStopping(NamedTuple):
  """init() -> state; update(state, step, value) -> (state, improved)."""

  init: Callable[[], EarlyStoppingState]
  update: Callable[[EarlyStoppingState, int, float], tuple[EarlyStoppingState, bool]]


def is_better(value: float, best: float | None, mode: str, min_delta: float) -> bool:
  """Whether `value` improves on `best` by more than `min_delta` ('min' or 'max' mode)."""
  if best is None:
    return math.isfinite(value)
  return value < best - min_delta if mode == "min" else value > best + min_delta


def early_stopping(mode: str, patience: int, min_delta: float = 0.0) -> EarlyStopping:
  """Stops after `patience` validations without an improvement (see the module docstring)."""
  if mode not in ("min", "max"):
    raise ValueError(f"early-stopping mode {mode!r}: use 'min' or 'max'")

  def init() -> EarlyStoppingState:
    return EarlyStoppingState()

  def update(state: EarlyStoppingState, step: int,
             value: float) -> tuple[EarlyStoppingState, bool]:
    improved = is_better(value, state.best_value, mode, min_delta)
    if improved:
      state = state._replace(best_value=value, best_step=step, evals_without_improvement=0)
    else:
      state = state._replace(evals_without_improvement=state.evals_without_improvement + 1)
    if patience and state.evals_without_improvement >= patience:
      state = state._replace(stopped_early=True)
    return state, improved

  return EarlyStopping(init, update)


def from_config(config) -> EarlyStopping:
  """Early stopping on val ``config.early_stopping_metric`` with config.patience, min_delta."""
  metric = config.early_stopping_metric
  if metric not in METRIC_MODES:
    raise ValueError(f"config.early_stopping_metric {metric!r} is not one of "
                     f"{sorted(METRIC_MODES)}")
  return early_stopping(METRIC_MODES[metric], int(config.patience), float(config.min_delta))
