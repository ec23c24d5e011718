"""Medians over repeats after warm-up, with the spread."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import numpy as np


@dataclasses.dataclass(frozen=True)
class Timing:
  """Seconds per call over `repeats` timed calls (after `warmup` untimed ones).

  spread = (max − min) / median: 0.05 means the slowest and fastest runs lie
  within 5% of the median.
  """
  median_s: float
  min_s: float
  max_s: float
  repeats: int
  warmup: int

  @property
  def spread(self) -> float:
    return (self.max_s - self.min_s) / self.median_s if self.median_s > 0 else 0.0

  def to_dict(self) -> dict[str, Any]:
    return dict(dataclasses.asdict(self), spread=self.spread)


def time_calls(fn: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> Timing:
  """Times fn() (which must block until its result is ready)."""
  for _ in range(warmup):
    fn()
  seconds = []
  for _ in range(max(1, repeats)):
    start = time.perf_counter()
    fn()
    seconds.append(time.perf_counter() - start)
  seconds = np.asarray(seconds)
  return Timing(float(np.median(seconds)), float(seconds.min()), float(seconds.max()),
                len(seconds), warmup)
