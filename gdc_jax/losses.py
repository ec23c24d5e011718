"""The four training losses of the paper, as pure functions.

Every loss has the signature ``loss(residual_pred, gray, truth, mask=None)``
with arrays [B, H, W, 1] (or [B, H, W]) in gray levels:
  * residual_pred  Φ(h_g), the network output,
  * gray           h_g, the quantized input,
  * truth          h_o, the float height map,
  * mask           optional validity (bool or {0, 1}), same shape.
The restored height is ĥ = h_g + Φ(h_g). Each loss is a mean over the valid
values it is defined on (pixels, forward-difference grid or interior), so
values are comparable across patch sizes; the paper writes sums.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp

from gdc_jax import geometry

LossFn = Callable[..., jnp.ndarray]


def _squeeze_channel(x):
  x = jnp.asarray(x)
  return x[..., 0] if x.ndim == 4 and x.shape[-1] == 1 else x


def _masked_mean(values, valid):
  """Mean of `values` [..., h, w] where `valid` [..., h, w] (None: everywhere)."""
  if valid is None:
    return jnp.mean(values)
  valid = valid.astype(values.dtype)
  return jnp.sum(values * valid) / jnp.maximum(jnp.sum(valid), 1.0)


def _prepare(residual_pred, gray, truth, mask):
  residual_pred, gray, truth = map(_squeeze_channel, (residual_pred, gray, truth))
  mask = None if mask is None else _squeeze_channel(mask).astype(bool)
  return gray + residual_pred, truth, mask


def height_loss(residual_pred, gray, truth, mask=None):
  """Eq. 5 ("L1" in the tables): mean ‖r − Φ(h_g)‖², r = h_o − h_g, per pixel."""
  restored, truth, mask = _prepare(residual_pred, gray, truth, mask)
  return _masked_mean(jnp.square(truth - restored), mask)


def laplacian_loss(residual_pred, gray, truth, mask=None):
  """Eq. 6 ("L2"): mean ‖Δh_o − Δ(h_g + Φ(h_g))‖² over the interior (5-point stencil)."""
  restored, truth, mask = _prepare(residual_pred, gray, truth, mask)
  err = jnp.square(geometry.laplacian(truth) - geometry.laplacian(restored))
  return _masked_mean(err, None if mask is None else geometry.interior_mask(mask))


def gradient_loss(residual_pred, gray, truth, mask=None):
  """Eq. 7 ("L3"): mean ‖∇h_o − ∇(h_g + Φ(h_g))‖² (forward differences, both components summed)."""
  restored, truth, mask = _prepare(residual_pred, gray, truth, mask)
  diff = geometry.gradient(truth) - geometry.gradient(restored)
  err = jnp.sum(jnp.square(diff), axis=-1)
  return _masked_mean(err, None if mask is None else geometry.forward_mask(mask))


def normal_loss(residual_pred, gray, truth, mask=None):
  """Eq. 4 (the paper's choice): mean ‖n(h_o) − n(h_g + Φ(h_g))‖² with n of Eq. 3."""
  restored, truth, mask = _prepare(residual_pred, gray, truth, mask)
  diff = geometry.normals(truth) - geometry.normals(restored)
  err = jnp.sum(jnp.square(diff), axis=-1)
  return _masked_mean(err, None if mask is None else geometry.forward_mask(mask))


LOSSES: dict[str, LossFn] = {
    "height": height_loss,
    "laplacian": laplacian_loss,
    "gradient": gradient_loss,
    "normal": normal_loss,
}


def get_loss(name: str) -> LossFn:
  """Looks a loss up by name: 'height', 'laplacian', 'gradient' or 'normal'."""
  try:
    return LOSSES[name]
  except KeyError:
    raise ValueError(f"unknown loss {name!r}; choose one of {sorted(LOSSES)}") from None
