"""gdc_jax: GDCNet geometric decontouring of quantized height maps, in JAX/Flax.

The one-call API:

    import gdc_jax
    restored = gdc_jax.restore(gray)          # [H, W] or [N, H, W] gray levels -> float32
    restored = gdc_jax.restore(levels16, bits=10)           # 10-bit levels in 0..1023
    restored = gdc_jax.restore(decoded, jpeg=True)          # a decoded JPEG: the JPEG model

``restore`` uses the weights shipped with the package (``model="auto"``:
"jpeg" for a JPEG input, "default" for 8-bit levels, "bitdepth" for any
other depth);
``load_model(name_or_path)`` loads shipped weights by name or any model
directory (or training workdir) by path, once per process. Heights are in
levels in and out (0..255 for 8-bit, 0..2^b − 1 for b bits: the problem is
scale-invariant, so heights stay in units of the step); round(restored) ==
gray for the rounding models (the consistency of Eq. 1, see
gdc_jax.restoration.inference).

Importing the package imports no JAX: the heavy modules load on first use,
so the `gdc` command answers `--help` at once.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["MAX_MODEL_BITS", "Model", "REFINE_JSON", "SHIPPED_MODELS", "auto_model", "load_model",
           "model_dir", "refine_weight", "resolve_refine", "restore", "shipped_model_dir"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

# Names of the weights shipped in gdc_jax/weights/<name>/: "default" (8-bit rounding),
# "jpeg" (decoded 8-bit JPEG, experiments/configs/jpeg_projected.py) and "bitdepth" (rounding
# at 1..7 and 9..10 bits, experiments/configs/bits.py); each README has how and how well.
SHIPPED_MODELS = ("default", "jpeg", "bitdepth")
# Deepest data the shipped models restore: "bitdepth" gains at 10 bits but is below 12-bit
# input on the real maps (gdc_jax/weights/bitdepth/README.md; the 8-bit model loses 2.5 /
# 5.4 dB against 10 / 12-bit input), so `gdc restore` and the page write 11..15-bit data through.
MAX_MODEL_BITS = 10
# A model folder's per-bit-depth cell refinement weights λ (experiments.tune_refine, on val).
REFINE_JSON = "refine.json"
# Default relief-mesh simplification bound of `gdc restore --mesh` and the page, gray levels (× z-scale).
DEFAULT_MESH_MAX_ERROR_LEVELS = 0.1


class Model(NamedTuple):
  """A loaded model: GDCNet params, its architecture and the saved metadata."""
  params: Any
  config: Any  # gdc_jax.core.models.ModelConfig
  metadata: dict
  path: Path


def auto_model(bits: int = 8, jpeg: bool = False) -> str:
  """The shipped model that model="auto" picks: "jpeg" for a JPEG, "default" at 8 bits, else "bitdepth"."""
  if jpeg:
    return "jpeg"
  return "default" if int(bits) == 8 else "bitdepth"


def refine_weight(model_path: str | os.PathLike, bits: int = 8) -> float:
  """λ of the cell refinement for `bits`-bit input with the model in `model_path` (0: none).

  From <model_path>/refine.json (REFINE_JSON, written by experiments.tune_refine
  on val images): {"weights": {"4": λ, ...}}; a model without one, or a depth
  it has no entry for, is not refined.
  """
  import json  # pylint: disable=g-import-not-at-top

  path = Path(model_path) / REFINE_JSON
  if not path.is_file():
    return 0.0
  try:
    weights = json.loads(path.read_text())["weights"]
    return float(weights.get(str(int(bits)), 0.0))
  except (ValueError, KeyError, TypeError) as err:
    raise ValueError(f"{path}: not a refinement table ({err})") from None


def resolve_refine(choice: str | float, model_path: str | os.PathLike, bits: int = 8) -> float:
  """λ of a refine choice: "auto" is :func:`refine_weight`, "off" 0, else the number λ >= 0."""
  if choice == "auto":
    return refine_weight(model_path, bits)
  if choice == "off":
    return 0.0
  try:
    weight = float(choice)
  except (TypeError, ValueError):
    weight = float("nan")
  if not weight >= 0.0:
    raise ValueError(f"refine must be 'auto', 'off' or a weight >= 0, got {choice!r}")
  return weight


def shipped_model_dir(name: str) -> Path:
  """The folder of the shipped weights called `name` (see SHIPPED_MODELS)."""
  if name not in SHIPPED_MODELS:
    raise ValueError(f"unknown shipped model {name!r}; use one of {', '.join(SHIPPED_MODELS)} "
                     "or the path of a model directory")
  return WEIGHTS_DIR / name


def model_dir(name_or_path: str | os.PathLike) -> Path:
  """The folder of shipped weights by name, or an existing model directory / workdir by path."""
  if isinstance(name_or_path, str) and name_or_path in SHIPPED_MODELS:
    return shipped_model_dir(name_or_path)
  path = Path(name_or_path)
  if not path.exists():
    raise FileNotFoundError(
        f"{name_or_path}: neither a shipped model ({', '.join(SHIPPED_MODELS)}) nor an existing path")
  return path.resolve()


@functools.lru_cache(maxsize=8)
def _load_cached(model_dir: str) -> Model:
  from gdc_jax.restoration import checkpoint  # pylint: disable=g-import-not-at-top
  path = checkpoint.resolve_model_dir(model_dir)
  params, config, metadata = checkpoint.load_model(path)
  return Model(params, config, metadata, path)


def load_model(name_or_path: str | os.PathLike = "default") -> Model:
  """Loads shipped weights by name ("default") or a model directory / workdir by path.

  Loaded models are cached per resolved path, so repeated calls are free.

  Raises:
    ValueError / FileNotFoundError: an unknown name or a missing path.
    gdc_jax.restoration.checkpoint.CheckpointError: not a model directory, or unreadable.
  """
  return _load_cached(str(model_dir(name_or_path)))


def restore(gray, *, model: str | os.PathLike | Model = "auto", bits: int | None = None,
            mask=None, ensemble: bool = False, tile: int | None = None,
            batch_size: int | None = None, progress: bool = False, jpeg: bool = False,
            refine: str | float = "auto", jpeg_table=None):
  """ĥ = h_g + Φ(h_g): restores quantized (or JPEG'd) height maps with a trained model.

  Args:
    gray: height maps in levels, [H, W] or [N, H, W]: uint8 (8-bit), uint16
      (b-bit levels 0..2^b − 1, or 16-bit container values whose step is
      detected, e.g. 10-bit data as multiples of 64: io.detect_depth), or
      float arrays of whole levels. A trailing channel axis ([H, W, 1]) is
      refused with a hint rather than read as N images.
    model: "auto" (:func:`auto_model`: "jpeg" when `jpeg`, "default" at 8
      bits, else "bitdepth"), a shipped model's
      name, a model directory / training workdir, or a Model from load_model.
    bits: the bit depth b of gray's levels (a step of 1 in 0..2^b − 1); None:
      8 for uint8 and for floats up to 255, detected for uint16, the bits
      of the largest value for larger floats.
    mask: optional bool validity of gray's shape; ĥ = h_g outside it.
    ensemble: average Φ over the 8 flips and rotations (self-ensemble; about
      8× the time, a few tenths of a dB better); round(ĥ) == h_g still holds.
    tile, batch_size: tiling of the network (gdc_jax.restoration.inference defaults).
    progress: a progress bar over the windows of large images.
    jpeg: gray is a decoded JPEG (8-bit); picks the JPEG model for "auto".
    refine: the cell refinement after the network (gdc_jax.restoration.inference,
      "Refinement"): "auto" is the model's weight for `bits`
      (:func:`refine_weight`, on val), "off" or 0 none, a number λ > 0 that weight.
    jpeg_table: the JPEG's luma quantization table [8, 8]
      (gdc_jax.core.jpeg.read_luma_table(path), or jpeg.quantization_table(q) for
      Pillow's quality q): ĥ is projected onto the maps that encode to the
      same coefficients (gdc_jax.restoration.inference, "JPEG"). None: no projection.

  Returns:
    float32 ĥ, the shape of gray, in gray's levels (container values for a
    uint16 gray with a detected step). round(ĥ) == h_g for the rounding
    models (residual bound 0.5); the JPEG model's residual is bounded by
    gdc_jax.core.jpeg.JPEG_RESIDUAL_BOUND instead.

  Raises:
    ValueError: a shape, dtype, bit depth or value the model cannot take, named.
  """
  import numpy as np  # pylint: disable=g-import-not-at-top
  from gdc_jax.restoration import inference  # pylint: disable=g-import-not-at-top
  from gdc_jax.files import input_policy  # pylint: disable=g-import-not-at-top

  gray = np.asarray(gray)
  if gray.ndim == 3 and gray.shape[-1] == 1 and gray.shape[0] > 1:
    raise ValueError(f"gray has shape {gray.shape}, which reads as {gray.shape[0]} images of "
                     f"{gray.shape[1]}x{gray.shape[2]} pixels; for one [H, W, 1] image pass "
                     "gray[..., 0]")
  if gray.ndim not in (2, 3):
    raise ValueError(f"gray must be [H, W] or [N, H, W], got shape {gray.shape}")
  if gray.dtype == np.bool_ or not (np.issubdtype(gray.dtype, np.integer)
                                    or np.issubdtype(gray.dtype, np.floating)):
    raise ValueError(f"gray must hold numbers (gray levels), got dtype {gray.dtype}")
  if bits is not None and not 1 <= int(bits) <= 16:
    raise ValueError(f"bits must be in 1..16, got {bits}")
  if jpeg and bits not in (None, 8):
    raise ValueError(f"a JPEG is 8-bit; bits={bits} does not apply to it")
  if jpeg_table is not None and not jpeg:
    raise ValueError("jpeg_table is for a decoded JPEG: pass jpeg=True")
  depth = None
  if bits is None and gray.dtype == np.uint16:
    depth = input_policy.detect_depth(gray, 16)
    if depth.step == 1.0:  # levels with a step of 1: their own range says the bits
      depth = None
      bits = max(8, int(gray.max(initial=0)).bit_length())
    else:
      bits = depth.bits
      gray = np.round((gray.astype(np.float64) - depth.offset) / depth.step)
  elif bits is None:
    top = float(gray.max(initial=0)) if gray.size else 0.0
    bits = 8 if top <= 255 else min(16, int(np.ceil(np.log2(top + 1))))
  top_level = 2**int(bits) - 1
  if gray.size and (gray.min() < 0 or gray.max() > top_level):
    raise ValueError(f"gray of dtype {gray.dtype} has values {gray.min():g}..{gray.max():g}, "
                     f"outside the {bits}-bit range 0..{top_level}")
  if isinstance(model, Model):
    loaded = model
  else:
    if model == "auto":
      model = auto_model(int(bits), jpeg)
    loaded = load_model(model)
  kwargs = {}
  if tile is not None:
    kwargs["tile"] = tile
  if batch_size is not None:
    kwargs["batch_size"] = batch_size
  restored = inference.restore(gray, loaded.params, loaded.config, mask=mask, progress=progress,
                               ensemble=ensemble, bits=int(bits),
                               refine_weight=resolve_refine(refine, loaded.path, int(bits)),
                               jpeg_table=jpeg_table, **kwargs)
  if depth is not None:  # back in the container's values
    restored = (restored.astype(np.float64) * depth.step + depth.offset).astype(np.float32)
  return restored
