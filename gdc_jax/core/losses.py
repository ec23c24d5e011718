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

A training loss is named by a spec: one name ('normal') or a weighted sum of
them ('normal+0.01*laplacian', weights finite and >= 0, default 1), parsed by
:func:`parse_loss_spec` and built by :func:`weighted_loss`.
"""

from __future__ import annotations

import math
import re
from typing import Callable, Sequence

import jax.numpy as jnp

from gdc_jax.core import geometry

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


def _check_batch_shapes(**arrays) -> None:
  """Each array must be [B, H, W] (after the channel squeeze) with H, W ≥ 2, all one shape.

  Shapes are static under jit, so this raises at trace time, naming the
  argument: a single [H, W, 1] image would otherwise be read as H images of
  W × 1 pixels, whose normals are empty and whose mean is NaN.
  """
  shapes = {}
  for name, x in arrays.items():
    if x.ndim != 3 or min(x.shape[1:]) < 2:
      hint = "; for one image add a batch axis (x[None])" if x.ndim in (2, 3) else ""
      raise ValueError(f"losses: {name} must be [B, H, W, 1] or [B, H, W] with H, W >= 2, got "
                       f"shape {tuple(x.shape)}{hint}")
    shapes[name] = tuple(x.shape)
  if len(set(shapes.values())) > 1:
    raise ValueError(f"losses: shapes differ: {shapes}")


def _prepare(residual_pred, gray, truth, mask):
  residual_pred, gray, truth = map(_squeeze_channel, (residual_pred, gray, truth))
  mask = None if mask is None else _squeeze_channel(mask).astype(bool)
  arrays = {"residual_pred": residual_pred, "gray": gray, "truth": truth}
  if mask is not None:
    arrays["mask"] = mask
  _check_batch_shapes(**arrays)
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


_TERM = re.compile(r"\s*(?:([0-9.eE+-]+)\s*\*\s*)?([a-z_]+)\s*")


def parse_loss_spec(spec: str) -> tuple[tuple[float, str], ...]:
  """'normal+0.01*laplacian' → ((1.0, 'normal'), (0.01, 'laplacian')): (weight, name) terms.

  Raises:
    ValueError: an unknown loss name, a malformed term, or a weight that is
      not a finite number >= 0; the message quotes the spec.
  """
  terms = []
  for text in re.split(r"(?<![0-9][eE])\+", str(spec)) if spec else [""]:
    match = _TERM.fullmatch(text)
    if match is None:
      raise ValueError(f"loss spec {spec!r}: cannot read the term {text.strip()!r}; write e.g. "
                       "'normal' or 'normal+0.01*laplacian'")
    weight_text, name = match.groups()
    try:
      weight = 1.0 if weight_text is None else float(weight_text)
    except ValueError:
      weight = math.nan
    if not (math.isfinite(weight) and weight >= 0):
      raise ValueError(f"loss spec {spec!r}: weight {weight_text!r} of {name!r} is not a finite "
                       "number >= 0")
    get_loss(name)  # raises for an unknown name
    terms.append((weight, name))
  return tuple(terms)


def weighted_loss(terms: Sequence[tuple[float, str]]) -> LossFn:
  """loss(Φ, h_g, h_o, mask) = Σ w · L_name over `terms`; a lone weight-1 term is that loss itself."""
  terms = tuple((float(w), name) for w, name in terms)
  if len(terms) == 1 and terms[0][0] == 1.0:
    return get_loss(terms[0][1])

  fns = tuple((w, get_loss(name)) for w, name in terms)

  def combined(residual_pred, gray, truth, mask=None):
    return sum(w * fn(residual_pred, gray, truth, mask) for w, fn in fns)

  combined.__name__ = "+".join(f"{w:g}*{name}" for w, name in terms)
  return combined
