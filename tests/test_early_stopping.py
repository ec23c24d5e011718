"""gdc_jax.training.early_stopping: the pure init/update pair."""

import pytest

from gdc_jax.training import early_stopping
from experiments.configs import default


def _run(stopper, values):
  state = stopper.init()
  flags = []
  for step, value in enumerate(values, start=1):
    state, improved = stopper.update(state, step, value)
    flags.append(improved)
  return state, flags


def test_min_mode_counts_evaluations_without_improvement():
  state, improved = _run(early_stopping.early_stopping("min", patience=2), [3.0, 2.0, 2.5, 2.0])
  assert improved == [True, True, False, False]
  assert state == early_stopping.EarlyStoppingState(best_value=2.0, best_step=2,
                                                    evals_without_improvement=2,
                                                    stopped_early=True)


def test_max_mode_min_delta_and_nan():
  stopper = early_stopping.early_stopping("max", patience=0, min_delta=0.5)
  state, improved = _run(stopper, [float("nan"), 1.0, 1.4, 2.0])
  assert improved == [False, True, False, True]
  assert (state.best_value, state.best_step, state.stopped_early) == (2.0, 4, False)


def test_the_state_is_json_and_update_is_pure():
  stopper = early_stopping.early_stopping("min", patience=1)
  state = stopper.init()
  new, _ = stopper.update(state, 1, 1.0)
  assert state == stopper.init()  # not modified
  assert early_stopping.EarlyStoppingState(**new._asdict()) == new


def test_from_config_checks_the_metric():
  config = default.get_config()
  assert isinstance(early_stopping.from_config(config), early_stopping.EarlyStopping)
  config.early_stopping_metric = "accuracy"
  with pytest.raises(ValueError, match="early_stopping_metric 'accuracy'"):
    early_stopping.from_config(config)
