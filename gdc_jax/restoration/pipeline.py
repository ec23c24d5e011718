"""THE restore: a decoded input and options → heights, and a record of what was done.

    ĥ = P(R_λ(h_g + clip(Φ(h_g))))

  * Φ: the network of the chosen model, tiled (gdc_jax.restoration.inference),
    optionally averaged over the 8 flips and rotations (``ensemble``);
  * R_λ: the cell refinement at low bit depths (below), λ = 0 none;
  * P: the projection of a decoded JPEG onto its DCT cells (below), none otherwise.

The Python API (gdc_jax.restore), `gdc restore`, the page and the
evaluation's model method all call :func:`restore`, so they cannot disagree:
it owns the model choice (registry.auto_model), the write-through rule, the
refinement weight and the JPEG projection.

Write-through. An input whose levels are not restored is returned as it is,
with the reason in the record: data above 8-bit precision that the input
policy does not quantize (``GrayInput.passthrough``: 16-bit data using all
16 bits, float data with more than 256 levels), and, under ``model="auto"``,
data deeper than registry.MAX_MODEL_BITS (deeper than the shipped models are
trained for). Naming a model restores such data with it.

Refinement (low bit depths). A b-bit terrace on a 256² relief is 2^(8 − b)
times as wide as an 8-bit one: at 4 bits wider than the network's receptive
field, whose output stays flat inside it. λ > 0 then smooths the network's
ĥ₀ inside the cell (gdc_jax.restoration.refine.box_refine):
ĥ = argmin E_thin-plate(h) + (λ/2)‖h − ĥ₀‖² subject to |h − h_g| ≤ the
residual clip, so consistency holds. λ per depth is tuned on val images per
model (experiments.tune_refine → <model>/refine.json; ``refine="auto"``).

JPEG. A decoded JPEG's consistency is not a cell around each pixel but a
cell around each DCT coefficient of each 8×8 block (gdc_jax.core.jpeg). With
the file's quantization table (``GrayInput.jpeg_table``), ĥ is projected
onto it after the network: the JPEG model's Φ is bounded by its c = 8
levels, the projection then keeps only what re-encodes to the same file.

Checked output. Before ĥ is returned (and so before any front end writes
it), :func:`check_restored` refuses heights that are not finite or that
leave the model's bound: |ĥ − h_g| ≤ c for a bounded model (the clip keeps
it to c − 1e-3, the refinement stays in that cell), ≤ 8·c after the JPEG
projection (nonexpansive per 8×8 block, with h_g in the set it projects
onto: the L2 distance of a block, hence each of its pixels, stays within
√64·c). A failure is a RestoreError naming the model: params that overflow
float32 (finite, so they pass the load check) give NaN here. λ is bounded by
MAX_REFINE_WEIGHT, where the refinement still computes in float32.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from gdc_jax import errors
from gdc_jax.core import jpeg
from gdc_jax.core import models
from gdc_jax.files import input_policy
from gdc_jax.restoration import inference
from gdc_jax.restoration import model_folder
from gdc_jax.restoration import refine as refine_lib
from gdc_jax.restoration import registry

PASSTHROUGH_REASON = "above 8-bit precision"
# Largest refinement weight λ (per squared gray level). The solver runs in float32 with the
# step 1/(L + λ) and the pull λ·(h − ĥ₀); λ = 1e39 is inf there (NaN out). At 1e6 the result
# is ĥ₀ clipped into the cell to 1e-3 (tests/test_refine.py), so larger λ add nothing.
MAX_REFINE_WEIGHT = 1e6


class RestoreError(errors.UserError, ValueError):
  """A restore that cannot give finite heights within the model's bound; names the model or option."""


class Record(NamedTuple):
  """What a restore did: the model (None when written through), the bits, λ and why written through."""

  model: str | None  # a shipped name, or the model folder's path
  bits: int
  refine_weight: float = 0.0  # λ of the cell refinement; 0: none
  ensemble: bool = False
  jpeg_projected: bool = False
  written_through: str | None = None  # why the levels were returned unrestored; None: restored


class Restoration(NamedTuple):
  """Restored levels (float32, the shape of the input's levels) and the record."""

  levels: np.ndarray
  record: Record


def written_through(gray: input_policy.GrayInput, model) -> str | None:
  """Why `gray` is returned unrestored with `model`, or None (module doc, "Write-through")."""
  if gray.passthrough:
    return PASSTHROUGH_REASON
  if model == registry.AUTO and gray.bits > registry.MAX_MODEL_BITS:
    return (f"{gray.bits}-bit data: the shipped models are trained on steps of up to "
            f"{registry.MAX_MODEL_BITS}-bit data")
  return None


def _model_label(model, loaded: registry.Model) -> str:
  return model if isinstance(model, str) and model in registry.SHIPPED_MODELS else str(loaded.path)


def restore(gray: input_policy.GrayInput, *,
            model: str | os.PathLike | registry.Model = registry.AUTO,
            refine: str | float = "auto", ensemble: bool = False, tile: int | None = None,
            batch_size: int | None = None, progress: bool = False) -> Restoration:
  """ĥ of `gray` (module doc) with `model`, and the record of what was done.

  Args:
    gray: the decoded input (gdc_jax.files.input_policy: read_gray_input for
      a file, levels_input for an array); its levels may be [H, W] or
      [N, H, W] (frames of one size, restored as one batch).
    model: "auto" (registry.auto_model of the input's bits and JPEG-ness), a
      shipped name, a model directory / training workdir, or a loaded Model.
    refine: "auto" (the model's refine.json weight for the input's bits),
      "off", or a weight 0 <= λ <= MAX_REFINE_WEIGHT.
    ensemble: average Φ over the 8 flips and rotations (about 8× the time).
    tile, batch_size: the network's tiling (inference defaults when None).
    progress: a progress bar over the windows of large images.

  Returns:
    Restoration: float32 levels (the input's b-bit levels; the heights as
    they are when written through) and the Record.

  Raises:
    ValueError: a shape, value or option the model cannot take, named.
    RestoreError (a ValueError): heights that are not finite or leave the
      model's bound, naming the model; a refine weight above MAX_REFINE_WEIGHT.
    CheckpointError / FileNotFoundError: a model that cannot be loaded.
  """
  levels = np.asarray(gray.levels)
  reason = written_through(gray, model)
  if reason is not None:
    return Restoration(levels.astype(np.float32),
                       Record(None, gray.bits, written_through=reason))
  name = registry.auto_model(gray.bits, gray.jpeg) if model == registry.AUTO else model
  loaded = registry.load_model(name)
  config = inference.as_model_config(loaded.config)
  weight = registry.resolve_refine(refine, loaded.path, gray.bits)
  if weight > MAX_REFINE_WEIGHT:
    source = (f" (the {gray.bits}-bit weight of {loaded.path / model_folder.REFINE_JSON})"
              if refine == "auto" else "")
    raise RestoreError(f"refine {weight:g}{source}: the refinement weight must be at most "
                       f"{MAX_REFINE_WEIGHT:g} (the refinement computes in float32, and a larger "
                       "weight keeps the network's surface all the same)")
  if weight and config.residual_bound != models.RESIDUAL_BOUND:
    raise ValueError(f"refine weight {weight:g} needs a rounding model (residual bound "
                     f"{models.RESIDUAL_BOUND}), this one has {config.residual_bound}")
  if gray.jpeg_table is not None and gray.bits != 8:
    raise ValueError(f"a JPEG is 8-bit; bits={gray.bits} does not apply to it")
  kwargs = {} if batch_size is None else {"batch_size": batch_size}
  single = levels.ndim == 2
  images = (levels[None] if single else levels).astype(np.float32)
  mask = None if gray.mask is None else np.asarray(gray.mask, bool)
  restored = inference.tiled_restore(images, loaded.params, config, tile=tile, progress=progress,
                                     mask=None if mask is None else (mask[None] if single else mask),
                                     ensemble=ensemble, bits=gray.bits, **kwargs)
  masks = [None] * len(images) if mask is None else (mask[None] if single else mask)
  if weight:
    clip = inference.residual_clip(config, gray.bits)
    restored = np.stack([refine_lib.box_refine(restored[i], images[i], masks[i], weight=weight,
                                               half_width_gray=clip)
                         for i in range(len(images))])
  if gray.jpeg_table is not None:
    restored = np.stack([jpeg.project_coefficients(restored[i], images[i], gray.jpeg_table)
                         for i in range(len(images))])
    if mask is not None:
      restored = np.where(masks, restored, images)
  record = Record(_model_label(name, loaded), gray.bits, weight, bool(ensemble),
                  gray.jpeg_table is not None)
  check_restored(restored, images, config, record)
  return Restoration(restored[0] if single else restored, record)


def check_restored(restored: np.ndarray, images: np.ndarray, config: models.ModelConfig,
                   record: Record) -> None:
  """Refuses ĥ [N, H, W] of h_g `images` that is not finite or leaves the bound (module doc).

  Raises:
    RestoreError: naming the model (record.model) and, with a refinement, its λ.
  """
  label = f"model {record.model}" + (f" with refine {record.refine_weight:g}"
                                     if record.refine_weight else "")
  finite = np.isfinite(restored)
  if not finite.all():
    bad = int(finite.size - np.count_nonzero(finite))
    raise RestoreError(f"{label}: its output holds {bad} NaN or Inf heights of {finite.size} "
                       "(params or model.json's input_scale/input_offset too large for "
                       "float32?)")
  if not config.bounded:
    return
  bound = config.residual_bound * (jpeg.BLOCK if record.jpeg_projected else 1)
  deviation = float(np.max(np.abs(restored.astype(np.float64) - images)))
  if deviation > bound:
    raise RestoreError(f"{label}: its output is {deviation:.6g} levels from the input, beyond "
                       f"the model's residual bound {bound:g}")
