"""Shading: closed-form intensities, light direction, false contours show."""

import numpy as np
import pytest

from gdc_jax.surfaces import shading


def test_light_direction_is_unit_and_upper_left_by_default():
  light = shading.light_direction()
  np.testing.assert_allclose(np.linalg.norm(light), 1.0, rtol=1e-6)
  assert light[0] < 0 and light[1] < 0 and light[2] > 0  # x left, y up the image, z up
  np.testing.assert_allclose(light[2], np.sin(np.radians(shading.DEFAULT_ELEVATION_DEG)), rtol=1e-6)


def test_flat_map_has_the_closed_form_intensity():
  e = np.radians(30.0)
  intensity = shading.shade(np.full((5, 6), 40.0), elevation_deg=30.0)
  half_z = (np.sin(e) + 1) / np.sqrt(np.cos(e) ** 2 + (np.sin(e) + 1) ** 2)
  want = shading.AMBIENT + shading.DIFFUSE * np.sin(e) + shading.SPECULAR * half_z**shading.SHININESS
  assert intensity.shape == (5, 6) and intensity.dtype == np.float32
  np.testing.assert_allclose(intensity, want, rtol=1e-5)


def test_slope_facing_the_light_is_brighter():
  x = np.arange(16, dtype=np.float32)
  towards = np.tile(x, (16, 1))  # rises to the right: n = (-1, 0, 1)/√2 faces the light from the left (az 180)
  away = np.tile(-x, (16, 1))
  lit = shading.shade(towards, azimuth_deg=180.0, elevation_deg=20.0)
  dark = shading.shade(away, azimuth_deg=180.0, elevation_deg=20.0)
  assert lit.mean() > dark.mean() + 0.3


def test_false_contours_show_and_smooth_heights_do_not():
  y, x = np.mgrid[:64, :64]
  smooth = 100 + 0.2 * x + 0.15 * y
  contoured = np.round(smooth)
  tv = lambda im: np.abs(np.diff(im, axis=1)).mean() + np.abs(np.diff(im, axis=0)).mean()
  assert tv(shading.shade(contoured)) > 20 * tv(shading.shade(smooth))


def test_mask_sets_background_and_before_after_layout():
  h = np.random.default_rng(0).uniform(0, 5, (10, 12))
  mask = np.ones(h.shape, bool)
  mask[:, :4] = False
  intensity = shading.shade(h, mask=mask)
  assert np.all(intensity[:, :3] == shading.BACKGROUND)
  image = shading.before_after(np.round(h), h)
  band = image.shape[0] - 10  # the captions' band above the panels
  assert band > 0 and image.shape[1] == 2 * 12 + 8 and image.dtype == np.uint8
  np.testing.assert_array_equal(image[band:], shading.side_by_side(
      shading.to_uint8(shading.shade(np.round(h))), shading.to_uint8(shading.shade(h))))
  with pytest.raises(ValueError):
    shading.shade(np.zeros((1, 5)))


def test_before_after_captions_stand_over_their_panels():
  h = np.add.outer(np.arange(64.0), np.arange(256.0)) / 4
  image = shading.before_after(np.round(h), h, labels=("before: 8-bit input", "after: restored"))
  band = image.shape[0] - 64
  assert band >= 1.5 * 20  # legible: text of 20 px or more over a 256 px panel
  caption = image[:band] < 128  # dark text on the white band
  assert caption[:, :256].any() and caption[:, 256 + 8:].any()  # one over each panel
  assert not caption[:, 256:256 + 8].any()  # none over the gap: each fits its panel


def test_a_caption_too_long_for_a_small_panel_keeps_its_first_words():
  h = np.add.outer(np.arange(24.0), np.arange(24.0)) / 4
  image = shading.before_after(np.round(h), h, labels=("before: 8-bit input", "after: restored"))
  band = image.shape[0] - 24
  caption = image[:band] < 128
  assert caption[:, :24].any() and caption[:, 24 + 8:].any()
  assert not caption[:, 24:24 + 8].any()  # "before" alone: it does not run into "after"
