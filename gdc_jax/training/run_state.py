"""The checkpoints of a training run: <workdir>/checkpoints/{latest,best}, with orbax.

Each checkpoint holds two items: 'state' (the train state pytree, restored
with the shardings of a template) and 'progress' (a JSON object: step,
best_metrics, final_metrics and the early-stopping state; see
gdc_jax.training.train.train_and_evaluate). 'latest' is saved after every validation
and is what a rerun resumes from; 'best' at the best validation so far.

A rerun resumes from the newest checkpoint that restores, latest or best: a
checkpoint with a missing or truncated file is reported (a warning naming
it), set aside as ``<step>.unreadable`` beside it, and the next older one is
tried. Temporary folders of a save that was killed are removed when the
managers open (orbax ``cleanup_tmp_directories``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import warnings
from pathlib import Path
from typing import Any, Iterator

import jax
import orbax.checkpoint as ocp

from gdc_jax.restoration import model_folder

LATEST = "latest"
BEST = "best"


def restore_checkpoint(manager: ocp.CheckpointManager, template: Any,
                       step: int | None = None) -> tuple[Any, dict]:
  """(state, progress) saved at `step` (default: the latest), laid out like `template`."""
  step = manager.latest_step() if step is None else step
  if step is None:
    raise model_folder.CheckpointError(f"{manager.directory}: no checkpoint")
  abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
  restored = manager.restore(step, args=ocp.args.Composite(
      state=ocp.args.StandardRestore(abstract), progress=ocp.args.JsonRestore()))
  return restored["state"], restored["progress"]


def _from_orbax(traceback) -> bool:
  while traceback is not None:
    if "-packages/orbax/" in traceback.tb_frame.f_code.co_filename.replace(os.sep, "/"):
      return True
    traceback = traceback.tb_next
  return False


def _ignore_closed_event_loops() -> None:
  """Silences the leftovers of a failed restore: 'Event loop is closed', orbax's orphaned reads.

  A restore that fails part-way leaves reads (tensorstore futures, orbax
  coroutines) that end after orbax closed its event loop; Python reports
  each as an unraisable exception with a traceback (dozens per failure),
  after the failure itself was raised. Every other unraisable exception
  goes to the previous hook.
  """
  previous = sys.unraisablehook
  if getattr(previous, "ignores_closed_loops", False):
    return

  def hook(unraisable):
    value = unraisable.exc_value
    if ((isinstance(value, RuntimeError) and str(value) == "Event loop is closed")
        or _from_orbax(unraisable.exc_traceback)):
      return
    previous(unraisable)

  hook.ignores_closed_loops = True
  sys.unraisablehook = hook
  warnings.filterwarnings("ignore", r"coroutine '_read_array\w*' was never awaited", RuntimeWarning)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
  """SIGINT and SIGTERM that arrive inside are delivered (to their handlers) when the block ends."""
  if threading.current_thread() is not threading.main_thread():
    yield
    return
  pending = []
  previous = {s: signal.signal(s, lambda signum, frame: pending.append(signum))
              for s in (signal.SIGINT, signal.SIGTERM)}
  try:
    yield
  finally:
    for signum, handler in previous.items():
      signal.signal(signum, handler)
    if pending:
      handler = previous[pending[0]]
      if callable(handler):
        handler(pending[0], None)
      else:
        os.kill(os.getpid(), pending[0])  # the default action, now that it is back


def _one_line(error: BaseException, limit: int = 300) -> str:
  text = " ".join(str(error).split()) or type(error).__name__
  return text if len(text) <= limit else text[:limit] + "…"


class RunCheckpoints:
  """The 'latest' (keeps `keep_latest`) and 'best' (keeps 1) CheckpointManagers of a run.

  Use as a context manager: leaving it waits for pending saves and closes both.
  """

  def __init__(self, directory: str | Path, keep_latest: int = 1):
    directory = Path(directory).absolute()
    # Each manager's barriers get their own key prefix: with several processes, 'best' and
    # 'latest' save the same step at once, and without a prefix both managers' barriers
    # have the same names. Suspected cause of one failure of tests/test_distributed.py (in
    # 1 of about 5 runs): the primary process finalized a save before the other process
    # had written its array metadata.
    options = lambda keep, which: ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=True, cleanup_tmp_directories=True,
        multiprocessing_options=ocp.options.MultiprocessingOptions(
            barrier_sync_key_prefix=f"gdc_{which}"))
    self.managers = {LATEST: ocp.CheckpointManager(directory / LATEST,
                                                   options=options(int(keep_latest), LATEST)),
                     BEST: ocp.CheckpointManager(directory / BEST, options=options(1, BEST))}

  @property
  def directory(self) -> Path:
    """The folder of the 'latest' checkpoints (the one a rerun resumes from)."""
    return Path(self.managers[LATEST].directory)

  def restore_latest(self, template: Any) -> tuple[Any, dict] | None:
    """(state, progress) of the newest checkpoint that restores, or None when there is none.

    Candidates are every step of 'latest' and 'best', newest first ('latest'
    before 'best' at one step). Unreadable ones are set aside (module docstring).

    Raises:
      model_folder.CheckpointError: there are checkpoints, but none restores.
    """
    candidates = sorted(((step, which) for which in (LATEST, BEST)
                         for step in self.managers[which].all_steps()),
                        key=lambda c: (-c[0], c[1] != LATEST))
    if not candidates:
      return None
    failed = []
    _ignore_closed_event_loops()  # before the first try: its callbacks may fire while it fails
    for step, which in candidates:
      path = Path(self.managers[which].directory) / str(step)
      try:
        state, progress = restore_checkpoint(self.managers[which], template, step)
      except Exception as e:  # pylint: disable=broad-except  (a missing or truncated file)
        failed.append((which, path, _one_line(e)))
        logging.warning("%s: checkpoint unreadable (%s); trying the one before it", path,
                        failed[-1][2])
        continue
      if failed:
        self._set_aside([(which_, path_) for which_, path_, _ in failed])
      logging.info("Resumed from step %d in %s", progress["step"], path)
      return state, progress
    raise model_folder.CheckpointError(
        f"{self.directory.parent}: none of the checkpoints restores into this config's train "
        "state (a different width or architecture than the run's, or damaged files: "
        + "; ".join(f"{path}: {reason}" for _, path, reason in failed) + ")")

  def _set_aside(self, bad: list[tuple[str, Path]]) -> None:
    """Renames unreadable step folders to <step>.unreadable, so new saves do not meet them."""
    if jax.process_index() == 0:
      for _, path in bad:
        target, n = path.with_name(f"{path.name}.unreadable"), 1
        while target.exists():  # set aside before, at the same step
          target, n = path.with_name(f"{path.name}.unreadable{n}"), n + 1
        path.rename(target)
    for which in {which for which, _ in bad}:
      self.managers[which].reload()

  def save(self, which: str, step: int, state: Any, progress: dict) -> None:
    """Saves (state, progress) at `step` in 'latest' or 'best' (asynchronously).

    Call it inside :func:`interrupts_deferred`: interrupted while orbax
    starts a save, orbax's writer threads fail with tracebacks. Leaving the
    RunCheckpoints finishes the save.
    """
    self.managers[which].save(step, args=ocp.args.Composite(
        state=ocp.args.StandardSave(state), progress=ocp.args.JsonSave(progress)))

  def last_good_step(self) -> int | None:
    """The step of the latest checkpoint once pending saves are written."""
    self.managers[LATEST].wait_until_finished()
    return self.managers[LATEST].latest_step()

  def close(self) -> None:
    """Waits for pending saves of both managers, then closes them."""
    for manager in self.managers.values():
      manager.wait_until_finished()
    for manager in self.managers.values():
      manager.close()

  def __enter__(self) -> "RunCheckpoints":
    return self

  def __exit__(self, *exc) -> None:
    self.close()
