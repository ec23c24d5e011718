"""Medians over repeats after warm-up, with the spread."""

from __future__ import annotations

import dataclasses
import os
import threading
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


def rss_bytes() -> int | None:
  """Resident set size of this process now (Linux /proc), or None elsewhere."""
  try:
    with open("/proc/self/statm", encoding="ascii") as f:
      return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
  except (OSError, ValueError, IndexError):
    return None


class PeakRss:
  """Highest resident set size while the `with` block runs, sampled every `interval_s`.

      with PeakRss() as peak:
        run()
      peak.peak_bytes, peak.start_bytes     # None where /proc is missing
  """

  def __init__(self, interval_s: float = 0.02):
    self.interval_s = interval_s
    self.start_bytes = self.peak_bytes = None
    self._stop = threading.Event()
    self._thread = None

  def _sample(self):
    while not self._stop.wait(self.interval_s):
      now = rss_bytes()
      if now is not None:
        self.peak_bytes = max(self.peak_bytes or 0, now)

  def __enter__(self) -> "PeakRss":
    self.start_bytes = self.peak_bytes = rss_bytes()
    if self.start_bytes is not None:
      self._thread = threading.Thread(target=self._sample, daemon=True)
      self._thread.start()
    return self

  def __exit__(self, *exc):
    self._stop.set()
    if self._thread is not None:
      self._thread.join()
      now = rss_bytes()
      if now is not None:
        self.peak_bytes = max(self.peak_bytes, now)
    return False
