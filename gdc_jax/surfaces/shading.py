"""Lit renderings of height maps, where false contours show.

A height map is shaded as the surface z = z_scale · h(x, y) seen from
straight above (orthographic view v = (0, 0, 1)) under one distant light:

    I = ambient + diffuse · max(0, n·l) + specular · max(0, n·b)^shininess
    b = (l + v) / ‖l + v‖                               (Blinn half vector)

with n the unit normal of :func:`gdc_jax.core.geometry.normals` (Eq. 3, forward
differences). Frame as in geometry: x along columns, y along rows (down the
image), z up. The light direction is given by its azimuth (degrees from +x
towards −y, i.e. counter-clockwise on screen; 135° = from the upper left)
and elevation (degrees above the horizon). A grazing light (low
elevation) turns every 1-level step of an 8-bit map into a visible band.

Normals live on the [H − 1, W − 1] grid; the rendering repeats the last row
and column so it has the map's shape [H, W].

The normals are computed in float32: a slope z_scale·Δh whose square
overflows it gives a zero or NaN normal, i.e. a black rendering. :func:`shade`
refuses such a z_scale (ShadeError naming it, checked before computing), and
a map with no face to shade (every face reads an invalid pixel).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from gdc_jax.core import geometry
from gdc_jax.surfaces import relief

DEFAULT_AZIMUTH_DEG = 135.0
DEFAULT_ELEVATION_DEG = 25.0
AMBIENT = 0.08
DIFFUSE = 0.82
SPECULAR = 0.25
SHININESS = 40.0
BACKGROUND = 0.0
# The steepest slope z_scale·Δh shaded: 1 + f_x² + f_y² stays finite in float32 (about 9e18).
MAX_SLOPE = math.sqrt(relief.FLOAT32_MAX / 4.0)
CAPTION_PX_RANGE = (8, 28)  # text size of captions (captioned), pixels
CAPTION_VALUE = 40  # gray of the caption text on the white band


class ShadeError(relief.ReliefError):
  """A parameter (z_scale, mask, height) that cannot be shaded; names it as ReliefError does
  (a front end: ``error.named("--shade-z-scale")``)."""


def light_direction(azimuth_deg: float = DEFAULT_AZIMUTH_DEG,
                    elevation_deg: float = DEFAULT_ELEVATION_DEG) -> np.ndarray:
  """Unit vector towards the light, l = (cos e·cos a, −cos e·sin a, sin e), [3]."""
  a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
  return np.array([np.cos(e) * np.cos(a), -np.cos(e) * np.sin(a), np.sin(e)], np.float32)


@jax.jit
def _intensity(height, light, half, z_scale, ambient, diffuse, specular, shininess, mask):
  n = geometry.normals(height, z_scale)  # [H-1, W-1, 3]
  lambert = jnp.maximum(n @ light, 0.0)
  blinn = jnp.maximum(n @ half, 0.0) ** shininess
  intensity = ambient + diffuse * lambert + specular * blinn
  if mask is not None:
    intensity = jnp.where(geometry.forward_mask(mask), intensity, BACKGROUND)
  intensity = jnp.pad(intensity, ((0, 1), (0, 1)), mode="edge")
  return jnp.clip(intensity, 0.0, 1.0)


def shade(height_gray, *, z_scale: float = 1.0, azimuth_deg: float = DEFAULT_AZIMUTH_DEG,
          elevation_deg: float = DEFAULT_ELEVATION_DEG, ambient: float = AMBIENT,
          diffuse: float = DIFFUSE, specular: float = SPECULAR, shininess: float = SHININESS,
          mask=None) -> np.ndarray:
  """Lambertian + Blinn–Phong intensity of a height map, float32 [H, W] in [0, 1].

  Args:
    height_gray: [H, W] heights in gray levels (H, W ≥ 2).
    z_scale: z = z_scale · height (exaggeration; 1 = one level per pixel).
    azimuth_deg, elevation_deg: light direction (see module docstring).
    ambient, diffuse, specular, shininess: the terms of I above.
    mask: optional [H, W] validity; pixels whose face reads an invalid
      pixel are set to BACKGROUND.
  """
  height = np.asarray(height_gray, np.float32)
  if height.ndim != 2 or min(height.shape) < 2:
    raise ValueError(f"shade needs a [H, W] height map with H, W >= 2, got {height.shape}")
  mask = None if mask is None else np.asarray(mask, bool)
  _check_slopes(height, mask, z_scale)
  light = light_direction(azimuth_deg, elevation_deg)
  half = light + np.array([0.0, 0.0, 1.0], np.float32)
  half = half / np.linalg.norm(half)
  intensity = _intensity(height, light, half, np.float32(z_scale), np.float32(ambient),
                         np.float32(diffuse), np.float32(specular), np.float32(shininess), mask)
  return np.asarray(intensity, np.float32)


def _check_slopes(height: np.ndarray, mask: np.ndarray | None, z_scale: float) -> None:
  """Refuses what shade cannot light (module doc): no valid face, NaN/Inf at valid ones, a
  z_scale whose steepest slope exceeds MAX_SLOPE. Python floats and float64: no warnings."""
  if mask is not None and mask.shape != height.shape:
    raise ValueError(f"mask shape {mask.shape} differs from the height map's {height.shape}")
  if not abs(z_scale) <= relief.FLOAT32_MAX:
    raise ShadeError("z_scale", z_scale,
                     f"is not a number within float32's {relief.FLOAT32_MAX:.4g}")
  forward = lambda m: m[:-1, :-1] & m[:-1, 1:] & m[1:, :-1]  # geometry.forward_mask, in numpy
  valid = np.ones((height.shape[0] - 1, height.shape[1] - 1), bool)
  if mask is not None:
    valid = forward(mask)
    if not valid.any():
      raise ShadeError("mask", None, "no pixel is valid with its right and lower neighbours: "
                       "nothing to shade")
  bad = valid & ~forward(np.isfinite(height))
  if bad.any():
    raise ShadeError("height", None, f"{int(bad.sum())} faces read NaN or Inf heights at valid "
                     "pixels; mark them invalid with mask")
  corner = height[:-1, :-1].astype(np.float64)
  with np.errstate(invalid="ignore"):  # NaN or Inf only at the faces left out by `valid`
    steps = [np.abs(height[:-1, 1:] - corner), np.abs(height[1:, :-1] - corner)]
  steepest = max(float(np.max(step, where=valid, initial=0.0)) for step in steps)
  if not abs(z_scale) * steepest <= MAX_SLOPE:
    raise ShadeError("z_scale", z_scale, f"makes slopes of up to {abs(z_scale) * steepest:g} "
                     f"(steps of {steepest:g} levels), too steep for float32 normals (at most "
                     f"{MAX_SLOPE:.3g}); lower it")


def to_uint8(intensity) -> np.ndarray:
  """[0, 1] intensity → uint8 with gamma 2.2 (display encoding)."""
  encoded = np.power(np.clip(np.asarray(intensity, np.float64), 0.0, 1.0), 1.0 / 2.2)
  return np.round(encoded * 255.0).astype(np.uint8)


def side_by_side(*images, gap_px: int = 8, gap_value: int = 255) -> np.ndarray:
  """Images [H, W] (same H) joined left to right with white gaps, [H, ΣW + gaps]."""
  images = [np.asarray(im) for im in images]
  rows = {im.shape[0] for im in images}
  if len(rows) != 1:
    raise ValueError(f"images differ in height: {sorted(rows)}")
  gap = np.full((images[0].shape[0], gap_px), gap_value, images[0].dtype)
  parts = []
  for k, im in enumerate(images):
    if k:
      parts.append(gap)
    parts.append(im)
  return np.concatenate(parts, axis=1)


def captioned(images, captions, *, gap_px: int = 8, gap_value: int = 255) -> np.ndarray:
  """side_by_side(images) under a white band with each image's caption above it, uint8.

  The text (Pillow's default font, dark gray) is as large as every caption
  fits its image's width allows, between CAPTION_PX_RANGE; the band is 1.5×
  that. A caption too long for its image even at the smallest size keeps its
  words before ':' ("before: 8-bit input" → "before"). Returns [band + H, ΣW + gaps].
  """
  from PIL import Image, ImageDraw, ImageFont  # pylint: disable=g-import-not-at-top

  images = [np.asarray(im, np.uint8) for im in images]
  joined = side_by_side(*images, gap_px=gap_px, gap_value=gap_value)
  smallest, largest = CAPTION_PX_RANGE
  size = max(smallest, min(largest, min(im.shape[1] for im in images) // 12))
  measure = ImageDraw.Draw(Image.new("L", (1, 1)))

  def fits(text, image, px):
    return measure.textlength(text, font=ImageFont.load_default(px)) <= image.shape[1] - px // 2

  while size > smallest and not all(fits(t, im, size) for t, im in zip(captions, images)):
    size -= 1
  captions = [t if fits(t, im, size) else t.split(":")[0] for t, im in zip(captions, images)]
  font = ImageFont.load_default(size)
  band = Image.new("L", (joined.shape[1], int(round(1.5 * size))), gap_value)
  pen = ImageDraw.Draw(band)
  left = 0
  for text, im in zip(captions, images):
    pen.text((left + size // 4, band.height // 2), text, fill=CAPTION_VALUE, font=font,
              anchor="lm")
    left += im.shape[1] + gap_px
  return np.concatenate([np.asarray(band, np.uint8), joined], axis=0)


def before_after(gray, restored, labels=("before", "after"), **shade_kwargs) -> np.ndarray:
  """uint8 rendering: the quantized input (false contours) left, the restored map right, each
  lit (shade) and captioned with its label (captioned), [band + H, 2W + gap]."""
  return captioned([to_uint8(shade(gray, **shade_kwargs)),
                    to_uint8(shade(restored, **shade_kwargs))], labels)
