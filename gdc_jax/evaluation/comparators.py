"""The methods an evaluation compares, and the tuning of the classical ones on val.

A *method* maps (h_g, mask) to ĥ: a trained model (:func:`checkpoint_method`,
through the one restore, gdc_jax.restoration.pipeline.restore) or a classical
baseline (:func:`baseline_method`, gdc_jax.evaluation.baselines) whose
parameters are tuned on the VALIDATION split of a dataset
(:func:`tune_baselines`, cached as JSON), never on test images. The 8-bit
input itself (baseline '8bit', ĥ = h_g) is always the first row.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
import time
from typing import Any, Mapping, Sequence

import numpy as np

from gdc_jax.core import jpeg
from gdc_jax.core import metrics
from gdc_jax.evaluation import baselines
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.files import input_policy
from gdc_jax.restoration import pipeline
from gdc_jax.restoration import registry

TUNED_PARAMS_JSON = "tuned_params.json"


@dataclasses.dataclass(frozen=True)
class Method:
  """A restoration method: restore(h_g [H, W], mask [H, W] bool) -> ĥ float32 [H, W].

  Deeper test images (:func:`degrade`, bits b ≠ 8) call restore(h_g, mask,
  bits=b) with h_g in b-bit levels, and ĥ is expected in the same levels.

  jitted: the method compiles per input shape, so :func:`evaluate` runs it
  once on the first image before timing. info: what it is (params, path),
  for the report.
  """

  name: str
  restore: datasets.RestoreFn
  jitted: bool = False
  info: Mapping[str, Any] = dataclasses.field(default_factory=dict)
  cache_dir: str | None = None  # keep each ĥ (and its seconds) here: see :func:`_restore_timed`


def parse_named_path(spec: str) -> tuple[str, str]:
  """'name=path' → (name, path); a bare path is named by its last component."""
  if "=" in spec:
    name, path = spec.split("=", 1)
    if not name or not path:
      raise ValueError(f"checkpoint {spec!r}: expected name=path")
    return name, path
  return Path(spec.rstrip("/")).name, spec


def checkpoint_method(name: str, path: str | os.PathLike, tile: int | None = None,
                      batch_size: int | None = None, ensemble: bool = False,
                      refine: bool = False, jpeg_projection: bool = True) -> Method:
  """A trained model (shipped name, model dir or training workdir) as a method, by the one restore.

  ĥ = gdc_jax.restoration.pipeline.restore of the image's levels with this model.
  ensemble: Φ averaged over the 8 flips and rotations.
  refine: then the cell refinement at the weight of the model's table for
  the image's bits (none where it has no entry).
  jpeg_projection: on a JPEG condition, project onto the quantization table
  of its quality (gdc_jax.core.jpeg.quantization_table), as `gdc restore`
  does with the file's table.
  """
  model = registry.load_model(path)

  def restore(gray, mask, bits=8, jpeg_quality=0):
    table = jpeg.quantization_table(jpeg_quality) if jpeg_quality and jpeg_projection else None
    levels = input_policy.GrayInput(gray, mask, False, int(bits), bool(jpeg_quality),
                                    jpeg_table=table)
    restored, _ = pipeline.restore(levels, model=model, refine="auto" if refine else "off",
                                   ensemble=ensemble, tile=int(tile) if tile else None,
                                   batch_size=int(batch_size) if batch_size else None)
    return np.asarray(restored, np.float32)

  config = model.config
  info = {"checkpoint": str(path), "width": config.width, "depth": config.depth,
          "architecture": config.architecture, "bounded": config.bounded, "ensemble": ensemble,
          "refine": refine, "jpeg_projection": jpeg_projection,
          **{k: v for k, v in model.metadata.items() if k == "loss"}}
  return Method(name=name, restore=restore, jitted=True, info=info)


def baseline_method(name: str, params: Mapping[str, Any] | None = None) -> Method:
  """A registered baseline with fixed parameters (tuned ones, see :func:`tune_baselines`)."""
  baseline = baselines.get_baseline(name)
  params = dict(params or {})

  def restore(gray, mask, bits=8, jpeg_quality=0):  # pylint: disable=unused-argument
    return baselines.run_baseline(name, gray, mask, **params)  # levels of any step, any input

  jitted = baseline.fn in (baselines.box_smoother, baselines.box_tv)
  return Method(name=name, restore=restore, jitted=jitted, info={"params": params})


def _tuning_source(images: Sequence[datasets.TestImage], source: str) -> dict[str, Any]:
  """What a tuning was done on (cache key): source description, image names and shapes."""
  return {"source": source, "images": [im.name for im in images],
          "shapes": [list(im.truth.shape) for im in images]}


def grid_edges(params: Mapping[str, Any], grid: Mapping[str, Sequence[Any]]) -> list[str]:
  """The parameters whose chosen value is the first or last of a grid axis of 2+ values.

  A tuned value on an edge means the best may lie beyond the grid (issue 26
  asks for grids wide enough that none does); tune_baselines warns and
  records them as "on_grid_edge".
  """
  return [k for k, values in grid.items()
          if len(values) > 1 and params.get(k) in (values[0], values[-1])]


def tune_baselines(names: Sequence[str], val_images: Sequence[datasets.TestImage], metric: str = "psnr",
                   cache_path: str | os.PathLike | None = None, source: str = "",
                   grids: Mapping[str, Mapping[str, Sequence[Any]]] | None = None
                   ) -> dict[str, dict[str, Any]]:
  """Tuned parameters per baseline, by :func:`gdc_jax.evaluation.baselines.tune` on VALIDATION images.

  Args:
    names: registered baselines.
    val_images: validation images (a dataset's val split; never the test set).
    metric: the tuning metric, a key of baselines.METRICS ('psnr', 'normal', ...).
    cache_path: JSON file of earlier tunings; an entry is reused when its
      metric and validation images (names, shapes, source) are the same, and
      new tunings are written back.
    source: a description of the validation set (dataset dir and split).
    grids: per baseline, a grid to search instead of its registry grid (e.g.
      baselines.JPEG_GRIDS for JPEG'd inputs, whose errors exceed a level).

  Returns:
    name -> {"params": dict, "metric": str, "val_score": float, "tuned_on": dict
             (the images and the grid searched), "grid_size": int, "on_grid_edge":
             [params whose value is an end of the grid: :func:`grid_edges`]}.
  """
  cache = {}
  if cache_path is not None and Path(cache_path).is_file():
    cache = formats.read_json(cache_path)
  pairs = [(im.gray, im.truth, im.mask) for im in val_images]
  grids = dict(grids or {})
  out = {}
  for name in names:
    baseline = baselines.get_baseline(name)
    grid = grids.get(name)
    searched = dict(grid or baseline.grid)
    tuned_on = dict(_tuning_source(val_images, source),
                    **({"grid": {k: list(v) for k, v in searched.items()}} if searched else {}))
    entry = cache.get(name)
    if entry and entry.get("metric") == metric and entry.get("tuned_on") == tuned_on:
      out[name] = entry
      continue
    if not baseline.grid:
      out[name] = {"params": dict(baseline.defaults), "metric": metric, "val_score": None,
                   "tuned_on": tuned_on, "grid_size": 1}
      continue
    if not pairs:
      raise ValueError(f"baseline {name!r} needs validation images to be tuned")
    start = time.perf_counter()
    best, table = baselines.tune(name, pairs, metric, grid=grid)
    score = next(row["score"] for row in table if row["params"] == best)
    logging.info("tuned %s on %d val images in %.1f s: %s (%s %.4g)", name, len(pairs),
                 time.perf_counter() - start, best, metric, score)
    edge = grid_edges(best, searched)
    if edge:
      logging.warning("tuned %s: %s on the edge of the grid searched; widen the grid "
                      "(gdc_jax.evaluation.baselines)", name,
                      ", ".join(f"{k} = {best[k]!r}" for k in edge))
    # A mean of per-image PSNRs is +inf when a val image comes out exact: null, as when untuned.
    out[name] = {"params": best, "metric": metric, "val_score": metrics.finite_or_none(score),
                 "tuned_on": tuned_on, "grid_size": len(table), "on_grid_edge": edge}
  if cache_path is not None:
    formats.write_json(cache_path, {**cache, **out})
  return out


def baseline_methods(names: Sequence[str], *, tune: bool = True,
                     val_images: Sequence[datasets.TestImage] = (), metric: str = "psnr",
                     cache_path: str | os.PathLike | None = None,
                     source: str = "",
                     grids: Mapping[str, Mapping[str, Sequence[Any]]] | None = None
                     ) -> list[Method]:
  """Baseline methods with parameters tuned on validation images (or registry defaults).

  grids: per baseline, a grid to search instead of its own (tune_baselines).

  Baselines that cannot run here (BM3D without its package) are skipped with
  a warning.
  """
  runnable = []
  for name in names:
    if baselines.get_baseline(name).available():
      runnable.append(name)
    else:
      logging.warning("baseline %s is not available here; skipped", name)
  if tune:
    tuned = tune_baselines(runnable, val_images, metric, cache_path, source, grids)
    return [baseline_method(n, tuned[n]["params"]) for n in runnable]
  return [baseline_method(n, baselines.get_baseline(n).defaults) for n in runnable]
