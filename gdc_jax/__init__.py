"""gdc_jax: GDCNet geometric decontouring of quantized height maps, in JAX/Flax.

The one-call API:

    import gdc_jax
    restored = gdc_jax.restore(gray)          # [H, W] or [N, H, W] gray levels -> float32

``restore`` uses the weights shipped with the package (``model="default"``);
``load_model(name_or_path)`` loads shipped weights by name or any model
directory (or training workdir) by path, once per process. Heights are in
gray levels (0..255) in and out; round(restored) == gray for the bounded
models (the consistency of Eq. 1, see gdc_jax.inference).

Importing the package imports no JAX: the heavy modules load on first use,
so the `gdc` command answers `--help` at once.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["Model", "SHIPPED_MODELS", "load_model", "restore", "shipped_model_dir"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

# Names of the weights shipped in gdc_jax/weights/<name>/.
SHIPPED_MODELS = ("default",)


class Model(NamedTuple):
  """A loaded model: GDCNet params, its architecture and the saved metadata."""
  params: Any
  config: Any  # gdc_jax.models.ModelConfig
  metadata: dict
  path: Path


def shipped_model_dir(name: str) -> Path:
  """The folder of the shipped weights called `name` (see SHIPPED_MODELS)."""
  if name not in SHIPPED_MODELS:
    raise ValueError(f"unknown shipped model {name!r}; use one of {', '.join(SHIPPED_MODELS)} "
                     "or the path of a model directory")
  return WEIGHTS_DIR / name


def _model_dir(name_or_path: str | os.PathLike) -> Path:
  if isinstance(name_or_path, str) and name_or_path in SHIPPED_MODELS:
    return shipped_model_dir(name_or_path)
  path = Path(name_or_path)
  if not path.exists():
    raise FileNotFoundError(
        f"{name_or_path}: neither a shipped model ({', '.join(SHIPPED_MODELS)}) nor an existing path")
  return path.resolve()


@functools.lru_cache(maxsize=8)
def _load_cached(model_dir: str) -> Model:
  from gdc_jax import checkpoint  # pylint: disable=g-import-not-at-top
  path = checkpoint.resolve_model_dir(model_dir)
  params, config, metadata = checkpoint.load_model(path)
  return Model(params, config, metadata, path)


def load_model(name_or_path: str | os.PathLike = "default") -> Model:
  """Loads shipped weights by name ("default") or a model directory / workdir by path.

  Loaded models are cached per resolved path, so repeated calls are free.

  Raises:
    ValueError / FileNotFoundError: an unknown name or a missing path.
    gdc_jax.checkpoint.CheckpointError: not a model directory, or unreadable.
  """
  return _load_cached(str(_model_dir(name_or_path)))


def restore(gray, *, model: str | os.PathLike | Model = "default", mask=None,
            ensemble: bool = False, tile: int | None = None,
            batch_size: int | None = None, progress: bool = False):
  """ĥ = h_g + Φ(h_g): restores quantized height maps with a trained model.

  Args:
    gray: 8-bit height maps in gray levels, [H, W] or [N, H, W]; uint8, or
      float arrays holding whole gray levels 0..255. A trailing channel axis
      ([H, W, 1]) is refused with a hint rather than read as N images.
    model: a shipped model's name, a model directory / training workdir, or
      a Model from load_model.
    mask: optional bool validity of gray's shape; ĥ = h_g outside it.
    ensemble: average Φ over the 8 flips and rotations (self-ensemble; about
      8× the time, a few tenths of a dB better); round(ĥ) == h_g still holds.
    tile, batch_size: tiling of the network (gdc_jax.inference defaults).
    progress: a progress bar over the windows of large images.

  Returns:
    float32 ĥ, the shape of gray, in gray levels.

  Raises:
    ValueError: a shape, dtype or value the model cannot take, named.
  """
  import numpy as np  # pylint: disable=g-import-not-at-top
  from gdc_jax import inference  # pylint: disable=g-import-not-at-top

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
  if np.issubdtype(gray.dtype, np.integer) and gray.dtype != np.uint8:
    if gray.size and (gray.min() < 0 or gray.max() > 255):
      raise ValueError(f"gray of dtype {gray.dtype} has values {gray.min()}..{gray.max()}, outside "
                       "the 8-bit range 0..255")
  loaded = model if isinstance(model, Model) else load_model(model)
  kwargs = {}
  if tile is not None:
    kwargs["tile"] = tile
  if batch_size is not None:
    kwargs["batch_size"] = batch_size
  return inference.restore(gray, loaded.params, loaded.config, mask=mask, progress=progress,
                           ensemble=ensemble, **kwargs)
