"""Tests of the height-map families: data_gen.noise, terrain, textures (32–64 px maps)."""

import numpy as np
import pytest

from data_gen import height_dataset
from data_gen import noise
from data_gen import terrain
from data_gen import textures
from gdc_jax.core import quantize

ALL_FAMILIES = sorted(height_dataset.FAMILIES)


def test_the_asked_families_exist():
  assert set(terrain.FAMILIES) == {"fbm", "ridged", "eroded", "stamps"}
  assert set(textures.FAMILIES) == {"panels", "rivets", "stone", "wood"}


@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_family_map_is_finite_in_range_deterministic_and_not_8bit(family):
  config = height_dataset.HeightConfig(families=(family,), resolution=48, num_maps=2, test_maps=0)
  height, spec = height_dataset.make_map(config, 1)
  again, _ = height_dataset.make_map(config, 1)
  other, _ = height_dataset.make_map(config, 2)
  assert height.shape == (48, 48) and height.dtype == np.float32
  assert np.all(np.isfinite(height)) and height.min() >= 0.0 and height.max() <= 255.0
  assert spec["family"] == family
  lo, span = spec["fit"]["lo"], spec["fit"]["span"]
  assert 40.0 <= span <= 255.0 and lo + span <= 255.0 + 1e-3
  np.testing.assert_allclose([height.min(), height.max()], [lo, lo + span], atol=1e-3)
  assert height.tobytes() == again.tobytes()  # a function of (seed, index)
  assert height.tobytes() != other.tobytes()
  residual = height - quantize.quantize(height)
  assert np.abs(residual).max() > 0.4 and np.abs(residual).mean() > 0.1  # rounding loses something


def _reference_perlin(offset, angle, x, y, cells):
  """Textbook Perlin noise at points (x, y): four corner ramps, quintic blend (no matrices)."""
  gx_pos, gy_pos = x * cells + offset[0], y * cells + offset[1]
  ix, iy = np.floor(gx_pos).astype(int), np.floor(gy_pos).astype(int)
  ix0, iy0 = ix.min(), iy.min()
  fx, fy = gx_pos - ix, gy_pos - iy
  fade = lambda t: t**3 * (t * (t * 6 - 15) + 10)
  out = np.zeros(np.broadcast_shapes(x.shape, y.shape))
  for di in (0, 1):
    for dj in (0, 1):
      a = angle[iy - iy0 + di, ix - ix0 + dj]
      ramp = np.cos(a) * (fx - dj) + np.sin(a) * (fy - di)
      out += (fade(fx) if dj else 1 - fade(fx)) * (fade(fy) if di else 1 - fade(fy)) * ramp
  return np.sqrt(2.0) * out


def test_gradient_noise_equals_textbook_perlin():
  x, y = noise.grid(16)
  got = noise.gradient_noise(np.random.default_rng(5), x, y, 3.0)
  rng = np.random.default_rng(5)
  offset = rng.uniform(0.0, 1.0, 2)
  angle = rng.uniform(0.0, 2.0 * np.pi, (5, 5))
  want = _reference_perlin(offset, angle, x.astype(np.float64), y.astype(np.float64), 3.0)
  np.testing.assert_allclose(got, want, atol=1e-5)
  assert got.flags["C_CONTIGUOUS"] and np.abs(got).max() <= 1.0 + 1e-5


def test_fbm_and_ridged_skip_octaves_finer_than_pixels():
  assert noise.octave_cells(2.0, 2.0, 10, 32) == [2.0, 4.0, 8.0, 16.0]
  x, y = noise.grid(32)
  h = noise.fbm(np.random.default_rng(0), x, y, 2.0, 8, resolution=32)
  r = noise.ridged(np.random.default_rng(0), x, y, 2.0, 8, resolution=32)
  assert h.shape == r.shape == (32, 32) and np.abs(h).max() <= 1.0 and r.min() >= 0.0


def test_erosion_conserves_material():
  rng = np.random.default_rng(1)
  x, y = noise.grid(40)
  height = 20.0 * noise.fbm(rng, x, y, 3.0, 4) + 10.0
  eroded = terrain.hydraulic_erosion(height, 60, rain=0.05, capacity=1.0, max_erosion=0.05)
  assert eroded.sum() == pytest.approx(height.sum(), rel=1e-4)
  assert np.abs(eroded - height).max() > 1e-3  # something moved
  talus = 0.2
  settled = terrain.thermal_erosion(height, 400, talus=talus)
  assert settled.sum() == pytest.approx(height.sum(), rel=1e-4)
  steps = lambda h: max(np.abs(np.diff(h, axis=0)).max(), np.abs(np.diff(h, axis=1)).max())
  assert steps(settled) < steps(height) and steps(settled) < talus + 0.5


@pytest.mark.parametrize("profile", terrain.STAMP_PROFILES)
def test_stamp_profiles_vanish_at_the_rim(profile):
  r = np.array([0.0, 0.5, 1.0, 1.5])
  f = terrain.stamp_profile(profile, r, 2.0)
  assert f[2] == pytest.approx(0.0, abs=1e-6) and f[3] == 0.0
  if profile != "crater":
    assert f[0] == pytest.approx(1.0, abs=1e-3)


def test_voronoi_matches_brute_force():
  x, y = noise.grid(32)
  u, v = np.broadcast_arrays(0.7 * x + 0.3 * y, -0.3 * x + 0.7 * y)
  cells, jitter = 4.0, 0.9
  _, border, offset = textures.voronoi(u, v, cells, jitter, np.random.default_rng(2))
  px, py = u * cells, v * cells
  lo = int(np.floor(min(px.min(), py.min()))) - 1
  n = int(np.ceil(max(px.max(), py.max()))) - lo + 2
  rng = np.random.default_rng(2)
  seeds = (np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="xy"), -1) + 0.5
           + rng.uniform(-0.5, 0.5, (n, n, 2)).astype(np.float32) * jitter + lo).reshape(-1, 2)
  d2 = (px[..., None] - seeds[:, 0]) ** 2 + (py[..., None] - seeds[:, 1]) ** 2
  a = seeds[np.argmin(d2, -1)]
  np.testing.assert_allclose(offset, np.stack([px - a[..., 0], py - a[..., 1]]), atol=1e-4)
  edge = seeds[None, None] - a[..., None, :]
  length = np.linalg.norm(edge, axis=-1)
  mid = 0.5 * (seeds[None, None] + a[..., None, :])
  dist = -(((np.stack([px, py], -1)[..., None, :] - mid) * edge).sum(-1)) / np.maximum(length, 1e-6)
  want = np.where(length > 1e-6, dist, np.inf).min(-1)
  np.testing.assert_allclose(border, want, atol=1e-4)


def test_bevel_shapes_run_from_0_to_1():
  t = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
  for shape in textures.BEVEL_SHAPES:
    b = textures.bevel(t, shape)
    assert b[0] == b[1] == 0.0 and b[3] == b[4] == 1.0 and 0.0 < b[2] < 1.0


def test_textures_have_their_structure():
  # Panels: the grooves between panels sit at the bottom; rivets rise above their plates.
  p = textures.FAMILIES["panels"][0](np.random.default_rng(0), 64)
  p.update(groove=0.02, pillow=0.0, wear=0.0)
  p["undulation"]["amplitude"] = 0.0
  h = textures.FAMILIES["panels"][1](p, 64)
  assert h[0].max() == 0.0 and h.max() > 0.5  # the map's border is a groove
  r = textures.FAMILIES["rivets"][0](np.random.default_rng(0), 64)
  r.update(roughness=0.0, plate_jitter=0.0, layout=[[0.0, 1.0, 0.0, 1.0]])
  r["undulation"]["amplitude"] = 0.0
  plate = textures.FAMILIES["rivets"][1](r, 64)
  assert plate.max() > 1.0 + 1e-3  # domes above the plate level 1
