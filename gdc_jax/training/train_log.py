"""The log of a training run: metrics.jsonl and TensorBoard, the progress bar, one line per validation.

:class:`TrainLog` averages the train metrics since the last log, checks every
value read for NaN/Inf (:func:`check_finite` raises :class:`NonFiniteError`,
naming the last good checkpoint) and writes them through :class:`MetricWriter`
(metrics.jsonl, strict JSON, and TensorBoard); :func:`validation_line` is the
line printed per validation; :func:`trim_metrics_log` drops the rows past a
resumed run's step.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
import sys
import time

import jax
import numpy as np
import optax

from gdc_jax import errors
from gdc_jax.files import formats
from gdc_jax.training import run_state

METRICS_JSONL = "metrics.jsonl"

class NonFiniteError(errors.UserError, FloatingPointError):
  """Training met a NaN or Inf loss or gradient and stopped.

  Nothing is saved after the bad step, so ``checkpoints/latest`` still holds
  the last good train state (``last_good_step``) and a rerun resumes from it.
  """

  def __init__(self, message: str, step: int, last_good_step: int | None):
    super().__init__(message)
    self.step = step
    self.last_good_step = last_good_step


def trim_metrics_log(path: Path, last_step: int) -> int:
  """Rewrites a JSON-lines log without rows of step > last_step (or unreadable); returns the count dropped.

  A run resumed at step s redoes the steps after s, so their rows (written
  before a kill) would otherwise appear twice. Written atomically.
  """
  if not path.is_file():
    return 0
  kept, dropped = [], 0
  for line in path.read_text(encoding="utf-8").splitlines():
    try:
      row = json.loads(line)
      keep = int(row["step"]) <= last_step
    except (ValueError, TypeError, KeyError):
      keep = False
    if keep:
      kept.append(line)
    dropped += not keep
  if dropped:
    formats.write_text(path, "".join(f"{line}\n" for line in kept))
  return dropped


class MetricWriter:
  """TensorBoard scalars + a JSON-lines log, written by process 0 only.

  `start_step`: the step the run starts from; rows of later steps (written by
  a killed run) are dropped from metrics.jsonl, and TensorBoard is told to
  purge its events after it.
  """

  def __init__(self, workdir: Path, enabled: bool = True, start_step: int = 0):
    self.enabled = enabled
    self._tb = None
    self._jsonl = None
    if enabled:
      from tensorboardX import SummaryWriter  # pylint: disable=g-import-not-at-top

      trim_metrics_log(workdir / METRICS_JSONL, start_step)
      self._tb = SummaryWriter(logdir=str(workdir / "tensorboard"),
                               purge_step=start_step + 1 if start_step else None)
      self._jsonl = open(workdir / METRICS_JSONL, "a", encoding="utf-8")

  def write(self, step: int, split: str, values: dict[str, float]) -> None:
    """Logs `values` of `split` ('train', 'val') at `step`: TensorBoard and metrics.jsonl.

    A value None (not finite) is left out of TensorBoard and written as null.
    """
    if not self.enabled:
      return
    for key, value in values.items():
      if value is not None:  # None: not finite (metrics_lib.aggregate); null in the log
        self._tb.add_scalar(f"{split}/{key}", value, step)
    row = {"step": step, "split": split, **values}
    self._jsonl.write(formats.json_text(row, self._jsonl.name) + "\n")
    self._jsonl.flush()

  def close(self) -> None:
    """Closes the TensorBoard writer and metrics.jsonl (process 0; a no-op elsewhere)."""
    if self.enabled:
      self._tb.close()
      self._jsonl.close()

  def __enter__(self) -> "MetricWriter":
    return self

  def __exit__(self, *exc) -> None:
    self.close()


def check_finite(step: int, values: dict, checkpoints: run_state.RunCheckpoints) -> None:
  """Raises NonFiniteError if values' 'loss' or 'grad_norm' is NaN, Inf or None (nothing is saved).

  None is a validation value that was not finite (metrics_lib.aggregate).
  """
  bad = [k for k in ("loss", "grad_norm")
         if k in values and (values[k] is None or not math.isfinite(values[k]))]
  if bad:
    good = checkpoints.last_good_step()
    raise NonFiniteError(
        f"non-finite {' and '.join(bad)} ({', '.join(f'{k}={values[k]}' for k in bad)}) at "
        f"step {step}; stopped without saving. The last good train state is step {good} in "
        f"{checkpoints.directory}; lower config.lr, set config.grad_clip, or check the data "
        "batch at that step.", step=step, last_good_step=good)


class TrainLog:
  """Train metrics averaged over the steps since the last log; written, shown and checked.

  A step's metrics are read one step late (:meth:`add`), which keeps the
  device busy with the next step; every value read is checked for NaN/Inf.
  Throughput excludes the time between :meth:`write` (or
  :meth:`restart_clock`, after a validation) and the next steps.
  """

  def __init__(self, writer: MetricWriter, schedule: optax.Schedule, pixels_per_step: int,
               checkpoints: run_state.RunCheckpoints, bar=None):
    self.writer, self.schedule, self.pixels_per_step = writer, schedule, pixels_per_step
    self.checkpoints, self.bar = checkpoints, bar
    self.window: list[dict] = []
    self.pending = None  # (step, metrics on device)
    self.last: dict[str, float] = {}
    self.restart_clock()

  def restart_clock(self) -> None:
    """Starts the throughput window now: the time before it (a validation) is not training's."""
    self.window_start = time.perf_counter()

  def _read_pending(self) -> None:
    step, values = self.pending
    self.pending = None
    self.window.append(jax.device_get(values))
    check_finite(step, self.window[-1], self.checkpoints)

  def add(self, step: int, step_metrics: dict) -> None:
    """Records the metrics of `step` (still on device); reads those of the step before."""
    if self.pending is not None:
      self._read_pending()
    self.pending = (step, step_metrics)
    if self.bar is not None:
      self.bar.update(1)

  def write(self, step: int) -> dict[str, float]:
    """Means over the window, lr, steps/s and pixels/s, written at `step`; starts a new window."""
    self._read_pending()
    elapsed = time.perf_counter() - self.window_start
    log = {k: float(np.mean([w[k] for w in self.window])) for k in self.window[0]}
    log["lr"] = float(self.schedule(step - 1))
    log["steps_per_second"] = len(self.window) / max(elapsed, 1e-9)
    log["pixels_per_second"] = log["steps_per_second"] * self.pixels_per_step
    self.writer.write(step, "train", log)
    if self.bar is not None:
      # tqdm shows the rate (step/s or s/step); the postfix adds only the metrics.
      self.bar.set_postfix(loss=f"{log['loss']:.4g}", sat=f"{log['saturated_fraction']:.3f}")
    self.window, self.last = [], log
    self.restart_clock()
    return log

  def report(self, line: str) -> None:
    """One line for the user: above the progress bar when there is one, else logged."""
    if self.bar is not None:
      self.bar.write(line, file=sys.stderr)  # the bar's stream, so it is redrawn below
    else:
      logging.info("%s", line)

  def __enter__(self) -> "TrainLog":
    return self

  def __exit__(self, *exc) -> None:
    if self.bar is not None:
      self.bar.close()


def validation_line(step: int, val: dict[str, float]) -> str:
  """The one line shown per validation (metrics.jsonl and TensorBoard hold them all)."""
  show = lambda key, spec: "n/a" if val[key] is None else format(val[key], spec)
  return (f"step {step}: val loss {show('loss', '.4g')}, PSNR {show('psnr_db', '.3f')} dB "
          f"({show('psnr_gain_db', '+.3f')} over the 8-bit input), capped mean normal error "
          f"{show('capped_mean_deg', '.3f')}°")


def progress_bar(config, start_step: int):
  """A tqdm bar over config.steps (None when config.progress_bar is off)."""
  if not config.progress_bar:
    return None
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top

  return tqdm(total=config.steps, initial=start_step, desc="train", unit="step", dynamic_ncols=True)

