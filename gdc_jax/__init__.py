"""gdc_jax: GDCNet geometric decontouring of quantized height maps, in JAX/Flax.

The one-call API:

    import gdc_jax
    restored = gdc_jax.restore(gray)          # [H, W] or [N, H, W] gray levels -> float32
    restored = gdc_jax.restore(levels16, bits=10)           # 10-bit levels in 0..1023
    restored = gdc_jax.restore(decoded, jpeg=True)          # a decoded JPEG: the JPEG model

``restore`` uses the weights shipped with the package (``model="auto"``:
"jpeg" for a JPEG input, "default" for 8-bit levels, "bitdepth" for 1..10
bits; deeper data is returned as it is, with a warning, unless a model is
named). ``load_model(name_or_path)`` loads shipped weights by name or any
model directory (or training workdir) by path, once per process. Heights are
in levels in and out (0..255 for 8-bit, 0..2^b − 1 for b bits: the problem
is scale-invariant, so heights stay in units of the step); round(restored)
== gray for the rounding models (the consistency of Eq. 1).

All of them run the one restore, gdc_jax.restoration.pipeline.restore, as
`gdc restore`, the page and the evaluation do. The layers, lowest first:
core → files → surfaces → restoration → training → evaluation → apps.

Importing the package imports no JAX: the heavy modules load on first use,
so the `gdc` command answers `--help` at once.
"""

from __future__ import annotations

import os
import warnings

from gdc_jax.restoration.registry import MAX_MODEL_BITS, SHIPPED_MODELS, Model, auto_model, load_model

__all__ = ["MAX_MODEL_BITS", "Model", "SHIPPED_MODELS", "auto_model", "load_model", "restore"]


def restore(gray, *, model: str | os.PathLike | Model = "auto", bits: int | None = None,
            mask=None, ensemble: bool = False, tile: int | None = None,
            batch_size: int | None = None, progress: bool = False, jpeg: bool = False,
            refine: str | float = "auto", jpeg_table=None):
  """ĥ = h_g + Φ(h_g): restores quantized (or JPEG'd) height maps with a trained model.

  Args:
    gray: height maps in levels, [H, W] or [N, H, W]: uint8 (8-bit), uint16
      (b-bit levels 0..2^b − 1, or 16-bit container values whose step is
      detected, e.g. 10-bit data as multiples of 64), or float arrays of
      whole levels (gdc_jax.files.input_policy.levels_input). A trailing
      channel axis of 1, 3 or 4 ([H, W, 1], RGB, RGBA) is refused with a hint
      rather than read as N images; so are fractions (levels / 255: multiply
      by 255), other non-whole floats (already heights) and NaN/inf.
    model: "auto" (:func:`auto_model`: "jpeg" when `jpeg`, "default" at 8
      bits, else "bitdepth"; data deeper than MAX_MODEL_BITS is returned as
      it is, with a warning), a shipped model's name, a model directory /
      training workdir, or a Model from load_model.
    bits: the bit depth b of gray's levels (a step of 1 in 0..2^b − 1); None:
      8 for uint8 and for floats up to 255, detected for uint16, the bits
      of the largest value for larger floats.
    mask: optional bool validity of gray's shape; ĥ = h_g outside it.
    ensemble: average Φ over the 8 flips and rotations (self-ensemble; about
      8× the time, a few tenths of a dB better); round(ĥ) == h_g still holds.
    tile, batch_size: tiling of the network (gdc_jax.restoration.inference defaults).
    progress: a progress bar over the windows of large images.
    jpeg: gray is a decoded JPEG (8-bit); picks the JPEG model for "auto".
    refine: the cell refinement after the network
      (gdc_jax.restoration.pipeline, "Refinement"): "auto" is the model's
      weight for `bits` (its refine.json, tuned on val), "off" or 0 none, a
      number λ > 0 that weight.
    jpeg_table: the JPEG's luma quantization table [8, 8]
      (gdc_jax.core.jpeg.read_luma_table(path), or jpeg.quantization_table(q)
      for Pillow's quality q): ĥ is projected onto the maps that encode to
      the same coefficients (pipeline, "JPEG"). None: no projection.

  Returns:
    float32 ĥ, the shape of gray, in gray's levels (container values for a
    uint16 gray with a detected step). round(ĥ) == h_g for the rounding
    models (residual bound 0.5); the JPEG model's residual is bounded by
    gdc_jax.core.jpeg.JPEG_RESIDUAL_BOUND instead.

  Raises:
    ValueError: a shape, dtype, bit depth or value the model cannot take, named.
  """
  import numpy as np  # pylint: disable=g-import-not-at-top  (start-up time of `gdc --help`)
  from gdc_jax.files import input_policy  # pylint: disable=g-import-not-at-top  (start-up time)
  from gdc_jax.restoration import pipeline  # pylint: disable=g-import-not-at-top  (jax: start-up time)

  levels, depth = input_policy.levels_input(gray, bits=bits, mask=mask, jpeg=jpeg,
                                            jpeg_table=jpeg_table)
  restored, record = pipeline.restore(levels, model=model, refine=refine, ensemble=ensemble,
                                      tile=tile, batch_size=batch_size, progress=progress)
  if record.written_through:
    warnings.warn(f"gdc_jax.restore: {record.written_through}; returned as it is "
                  "(name a model to restore it)", stacklevel=2)
  if depth is not None:  # back in the container's values
    restored = (restored.astype(np.float64) * depth.step + depth.offset).astype(np.float32)
  return restored
