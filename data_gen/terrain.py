"""Procedural terrain height maps, float heights written directly (no render).

Families (``FAMILIES``: name → (sample_params, build)):

  fbm      fractional Brownian motion of gradient noise, optionally domain-warped,
           with a height redistribution hᵉ (e > 1 flattens the lowlands into the
           gentle slopes where 8-bit terraces are widest);
  ridged   Musgrave's ridged multifractal (sharp crests, smooth valleys);
  eroded   fbm or ridged, then hydraulic erosion (rain, water flow to the 4
           neighbours, sediment capacity ∝ flow × slope) and thermal erosion
           (material above the talus slope slides down);
  stamps   sums of radial falloff stamps, as sculpting brushes leave them
           (smooth hills, peaks, domes, mesas, craters, raised or dug).

`sample_params(rng, resolution) -> dict` draws JSON-able parameters (including
the seed of the noise; the resolution only widens the size ranges, see
`zoom`); `build(params, resolution) -> float32 [R, R]` is a pure function of
them, in arbitrary units (height_dataset fits it to gray levels). Sizes are in
map units (the map is [0, 1]², see noise.py), so parameters mean the same
surface at every resolution.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from data_gen import noise

# Hydraulic erosion runs on a grid of at most this side; on larger maps its
# height change is upsampled (channels stay a few pixels wide, and 1024² maps
# take seconds, not minutes).
EROSION_GRID = 256
REFERENCE_RESOLUTION = 256
_EPS = 1e-12


def random_seed(rng: np.random.Generator) -> int:
  """A seed in [0, 2³¹ − 1) drawn from `rng`, for a noise field of its own."""
  return int(rng.integers(2**31 - 1))


def zoom(resolution: int) -> float:
  """max(1, R / REFERENCE_RESOLUTION): how much finer than at 256² a sampler may draw features.

  Samplers widen their ranges of feature sizes by this factor (toward smaller
  features, in map units), so a large map covers the pixel-scale slopes of a
  small one as well as its own broad shapes.
  """
  return max(1.0, resolution / REFERENCE_RESOLUTION)


def log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
  """A number in [lo, hi) whose logarithm is uniform (for scales: each octave equally likely)."""
  return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def normalize01(h: np.ndarray) -> np.ndarray:
  """(h − min h)/(max h − min h), or zeros for a flat map."""
  h = np.asarray(h, np.float32)
  lo, hi = float(h.min()), float(h.max())
  return (h - lo) / (hi - lo) if hi > lo else np.zeros_like(h)


def warped_field(rng: np.random.Generator, resolution: int, warp: float, warp_cells: float,
                 field_fn) -> np.ndarray:
  """field_fn(x, y) on the map grid, domain-warped: f(p + warp·(fbm₁(p), fbm₂(p))).

  The field is made on a canvas padded by the largest displacement and
  resampled bilinearly at the displaced points (noise.sample).
  """
  if warp <= 0:
    return field_fn(*noise.grid(resolution))
  pad = int(np.ceil(warp * resolution)) + 1
  field = field_fn(*noise.grid(resolution, pad))
  x, y = noise.grid(resolution)
  dx = noise.fbm(rng, x, y, warp_cells, 3, resolution=resolution)
  dy = noise.fbm(rng, x, y, warp_cells, 3, resolution=resolution)
  return noise.sample(field, pad, resolution, x + warp * dx, y + warp * dy)


# ----------------------------------------------------------------------------
# fBm and ridged noise


def _sample_octaves(rng, cells: tuple[float, float], octaves: tuple[int, int], warp: float,
                    exponent: tuple[float, float]) -> dict[str, Any]:
  """The parameters fbm and ridged share: lattice, octaves, domain warp, redistribution."""
  return {"noise_seed": random_seed(rng), "base_cells": log_uniform(rng, *cells),
          "octaves": int(rng.integers(*octaves)), "lacunarity": float(rng.uniform(1.8, 2.2)),
          "warp": float(rng.uniform(0.0, warp)) if rng.random() < 0.5 else 0.0,
          "warp_cells": float(rng.uniform(1.0, 4.0)), "exponent": log_uniform(rng, *exponent)}


def _shaped(p: dict[str, Any], resolution: int, field_fn) -> np.ndarray:
  """normalize(field_fn(rng, x, y) domain-warped)^exponent."""
  rng = np.random.default_rng(p["noise_seed"])
  h = warped_field(rng, resolution, p["warp"], p["warp_cells"], lambda x, y: field_fn(rng, x, y))
  return normalize01(h) ** np.float32(p["exponent"])


def _sample_fbm(rng, resolution):
  return dict(_sample_octaves(rng, (0.7, 8.0 * zoom(resolution)), (4, 11), 0.25, (0.6, 3.0)),
              gain=float(rng.uniform(0.25, 0.65)))


def build_fbm(p: dict[str, Any], resolution: int) -> np.ndarray:
  """normalize(fbm(warped x, y))^exponent."""
  return _shaped(p, resolution, lambda rng, x, y: noise.fbm(
      rng, x, y, p["base_cells"], p["octaves"], p["lacunarity"], p["gain"], resolution))


def _sample_ridged(rng, resolution):
  return dict(_sample_octaves(rng, (1.0, 6.0 * zoom(resolution)), (5, 11), 0.2, (0.8, 2.5)),
              roughness=float(rng.uniform(0.8, 1.5)), offset=float(rng.uniform(0.9, 1.1)),
              gain=float(rng.uniform(1.5, 2.5)))


def build_ridged(p: dict[str, Any], resolution: int) -> np.ndarray:
  """normalize(ridged(warped x, y))^exponent."""
  return _shaped(p, resolution, lambda rng, x, y: noise.ridged(
      rng, x, y, p["base_cells"], p["octaves"], p["lacunarity"], p["roughness"], p["offset"],
      p["gain"], resolution))


# ----------------------------------------------------------------------------
# Erosion


def _edge_drops(a: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
  """Drops across the grid's edges: ((down, up) [H−1, W], (right, left) [H, W−1]).

  down[i, j] = max(a[i, j] − a[i + 1, j], 0) is the drop from a pixel to the one
  below, up[i, j] = max(a[i + 1, j] − a[i, j], 0) the drop from the one below
  to it; right and left likewise between columns j and j + 1.
  """
  dv = a[:-1] - a[1:]
  dh = a[:, :-1] - a[:, 1:]
  return (np.maximum(dv, 0.0), np.maximum(-dv, 0.0)), (np.maximum(dh, 0.0), np.maximum(-dh, 0.0))


def _sum_drops(drops) -> np.ndarray:
  """Σ of the drops from each pixel to its 4 neighbours, [H, W]."""
  (down, up), (right, left) = drops
  total = np.zeros((up.shape[0] + 1, up.shape[1]), up.dtype)
  total[:-1] += down
  total[1:] += up
  total[:, :-1] += right
  total[:, 1:] += left
  return total


def _exchange(a: np.ndarray, rate: np.ndarray | float, drops) -> None:
  """a −= what each pixel sends, += what it receives, in place: rate·drop along every edge.

  Pixel p sends rate[p]·drop(p → q) to each 4-neighbour q (a scalar rate or
  [H, W]); nothing leaves the map.
  """
  (down, up), (right, left) = drops
  r = np.broadcast_to(np.asarray(rate, a.dtype), a.shape)
  net_v = r[:-1] * down - r[1:] * up  # net flow from row i to row i + 1
  net_h = r[:, :-1] * right - r[:, 1:] * left
  a[:-1] -= net_v
  a[1:] += net_v
  a[:, :-1] -= net_h
  a[:, 1:] += net_h


def hydraulic_erosion(height: np.ndarray, iterations: int, rain: float = 0.01,
                      capacity: float = 4.0, erosion_rate: float = 0.3,
                      deposition_rate: float = 0.3, evaporation: float = 0.02,
                      max_erosion: float = 0.01) -> np.ndarray:
  """A vectorized rain / flow / sediment simulation on a 4-connected grid.

  Heights b and water w are in the same unit (pixels). Each step:
    w += rain;  H = b + w;  d_k = max(H − H_k, 0) toward neighbour k, D = Σ_k d_k;
    water moved m = min(w, D/4), sent ∝ d_k;
    capacity C = capacity · m · D;
    sediment s: erode min(erosion_rate (C − s), max_erosion) where s < C,
                deposit deposition_rate (s − C) where s > C;
    s travels with the water (the same fraction m/w of it);  w ← (1 − evaporation) w.
  Remaining sediment is deposited at the end. Edges are walls (no outflow).

  Args:
    height: [H, W] float.
    iterations: number of steps (a few hundred).

  Returns:
    The eroded heights [H, W] float32.
  """
  f32 = np.float32
  b = np.array(height, np.float32, order="C")
  w = np.zeros_like(b)
  s = np.zeros_like(b)
  for _ in range(int(iterations)):
    w += f32(rain)
    drops = _edge_drops(b + w)
    drop_sum = _sum_drops(drops)
    moved = np.minimum(w, f32(0.25) * drop_sum)
    excess = f32(capacity) * moved * drop_sum - s
    change = np.where(excess > 0, np.minimum(f32(erosion_rate) * excess, f32(max_erosion)),
                      f32(deposition_rate) * excess)
    b -= change
    s += change
    per_drop = moved / (drop_sum + f32(_EPS))  # water sent per unit of drop
    _exchange(s, per_drop * s / (w + f32(_EPS)), drops)
    _exchange(w, per_drop, drops)
    w *= f32(1.0 - evaporation)
  return b + s


def thermal_erosion(height: np.ndarray, iterations: int, talus: float, rate: float = 0.5) -> np.ndarray:
  """Material above the talus slope slides to lower neighbours.

  Per step, every pixel sends ¼·rate·max(h − h_k − talus, 0) to each
  4-neighbour k (talus in height units per pixel; rate ≤ 0.8 never
  overshoots the talus).
  """
  h = np.array(height, np.float32, order="C")
  talus = np.float32(talus)
  for _ in range(int(iterations)):
    dv = h[:-1] - h[1:]
    dh = h[:, :-1] - h[:, 1:]
    drops = ((np.maximum(dv - talus, 0.0), np.maximum(-dv - talus, 0.0)),
             (np.maximum(dh - talus, 0.0), np.maximum(-dh - talus, 0.0)))
    _exchange(h, np.float32(0.25 * rate), drops)
  return h


def _resize(a: np.ndarray, resolution: int) -> np.ndarray:
  import scipy.ndimage  # pylint: disable=g-import-not-at-top

  if a.shape[0] == resolution:
    return a
  return scipy.ndimage.zoom(a, resolution / a.shape[0], order=3, mode="nearest").astype(np.float32)


def _sample_eroded(rng, resolution):
  base_family = "ridged" if rng.random() < 0.5 else "fbm"
  base = FAMILIES[base_family][0](rng, resolution)
  base["exponent"] = log_uniform(rng, 1.0, 2.0)  # erosion wants peaks above valleys.
  return {"base_family": base_family, "base": base, "relief": float(rng.uniform(0.15, 0.6)),
          "iterations": int(rng.integers(80, 251)), "rain": log_uniform(rng, 0.002, 0.02),
          "capacity": log_uniform(rng, 20.0, 200.0), "erosion_rate": float(rng.uniform(0.1, 0.5)),
          "deposition_rate": float(rng.uniform(0.1, 0.5)),
          "evaporation": float(rng.uniform(0.01, 0.05)),
          "thermal_iterations": int(rng.integers(0, 30)),
          "talus_quantile": float(rng.uniform(0.7, 0.98))}


def build_eroded(p: dict[str, Any], resolution: int) -> np.ndarray:
  """Base terrain × relief (height range, map units), hydraulic then thermal erosion.

  Hydraulic erosion runs on a grid of side min(R, EROSION_GRID); its change is
  upsampled to R. Thermal erosion runs at R with the talus slope set to the
  `talus_quantile` quantile of the height steps between neighbours (only the
  steepest part moves).
  """
  base = FAMILIES[p["base_family"]][1](p["base"], resolution) * np.float32(p["relief"])
  side = min(resolution, EROSION_GRID)
  coarse = _resize(base, side) if side != resolution else base
  eroded = hydraulic_erosion(coarse * np.float32(side), p["iterations"], p["rain"], p["capacity"] / side,
                             p["erosion_rate"], p["deposition_rate"], p["evaporation"],
                             max_erosion=0.02) / np.float32(side)
  height = base + _resize(eroded - coarse, resolution)
  if p["thermal_iterations"]:
    height_px = height * np.float32(resolution)
    steps = np.concatenate([np.abs(np.diff(height_px, axis=0)).ravel(),
                            np.abs(np.diff(height_px, axis=1)).ravel()])
    talus = float(np.quantile(steps, p["talus_quantile"]))
    height = thermal_erosion(height_px, p["thermal_iterations"], talus) / np.float32(resolution)
  return height


# ----------------------------------------------------------------------------
# Brush stamps

STAMP_PROFILES = ("smooth", "gauss", "peak", "dome", "mesa", "crater")


def stamp_profile(kind: str, r: np.ndarray, sharpness: float) -> np.ndarray:
  """Radial falloff f(r), r = distance / radius (f(0) = 1 except craters, f = 0 for r ≥ 1).

    smooth  smoothstep(1 − r)           gauss  exp(−(3r)²/2)·(1 − r)⁺
    peak    ((1 − r)⁺)^sharpness       dome   √(1 − r²)
    mesa    smoothstep((1 − r)·sharpness)  (flat top, steep rim)
    crater  a rim at r = 0.7 over a bowl: smoothstep(1 − r) · (1 − 1.6 e^(−(r/0.45)²))
  """
  one_minus = np.clip(1.0 - r, 0.0, 1.0)
  if kind == "smooth":
    return noise.smoothstep(one_minus)
  if kind == "gauss":
    return np.exp(-0.5 * (3.0 * r) ** 2) * one_minus
  if kind == "peak":
    return one_minus**sharpness
  if kind == "dome":
    return np.sqrt(np.clip(1.0 - r * r, 0.0, 1.0))
  if kind == "mesa":
    return noise.smoothstep(one_minus * sharpness)
  if kind == "crater":
    return noise.smoothstep(one_minus) * (1.0 - 1.6 * np.exp(-((r / 0.45) ** 2)))
  raise ValueError(f"unknown stamp profile {kind!r}; use one of {STAMP_PROFILES}")


def _sample_stamps(rng, resolution):
  count = int(np.round(log_uniform(rng, 1.0, 60.0)))
  stamps = []
  for k in range(count):  # the first stamp is large and central: no map is nearly flat.
    stamps.append({
        "centre": rng.uniform(0.2, 0.8, 2).tolist() if k == 0 else rng.uniform(-0.1, 1.1, 2).tolist(),
        "radius": log_uniform(rng, 0.25, 0.6) if k == 0 else log_uniform(rng, 0.03 / zoom(resolution), 0.6),
        "aspect": float(rng.uniform(0.5, 1.0)), "angle": float(rng.uniform(0, np.pi)),
        "profile": STAMP_PROFILES[int(rng.integers(len(STAMP_PROFILES)))],
        "sharpness": float(rng.uniform(1.5, 4.0)),
        "amplitude": float(rng.uniform(0.2, 1.0) * (-1.0 if rng.random() < 0.25 else 1.0)),
        "combine": "raise" if rng.random() < 0.2 else "add"})
  return {"noise_seed": random_seed(rng), "stamps": stamps,
          "roughness": float(rng.uniform(0.0, 0.08)) if rng.random() < 0.6 else 0.0,
          "roughness_cells": log_uniform(rng, 8.0, 64.0 * zoom(resolution))}


def build_stamps(p: dict[str, Any], resolution: int) -> np.ndarray:
  """Σ of amplitude a · f(elliptic distance / radius), plus fbm roughness.

  An 'add' stamp adds a·f; a 'raise' stamp adds f·max(a − h, 0) (raises what is
  below the level a, leaves what is above), continuous since f(1) = 0.

  Each stamp is evaluated only on its bounding box.
  """
  rng = np.random.default_rng(p["noise_seed"])
  x, y = noise.grid(resolution)
  height = np.zeros((resolution, resolution), np.float32)
  for s in p["stamps"]:
    cx, cy = s["centre"]
    radius = s["radius"]
    i0 = int(np.clip(np.floor((cy - radius) * resolution), 0, resolution))
    i1 = int(np.clip(np.ceil((cy + radius) * resolution) + 1, 0, resolution))
    j0 = int(np.clip(np.floor((cx - radius) * resolution), 0, resolution))
    j1 = int(np.clip(np.ceil((cx + radius) * resolution) + 1, 0, resolution))
    if i1 <= i0 or j1 <= j0:
      continue
    dx, dy = x[:, j0:j1] - cx, y[i0:i1] - cy
    c, sn = np.cos(s["angle"]), np.sin(s["angle"])
    u, v = c * dx + sn * dy, (-sn * dx + c * dy) / s["aspect"]
    value = s["amplitude"] * stamp_profile(s["profile"], np.sqrt(u * u + v * v) / radius, s["sharpness"])
    window = height[i0:i1, j0:j1]
    if s["combine"] == "raise":  # a "raise to level" brush: h += f·max(a − h, 0).
      value = value * np.maximum(s["amplitude"] - window, 0.0) / s["amplitude"]
    height[i0:i1, j0:j1] = window + value
  if p["roughness"] > 0:
    height += p["roughness"] * noise.fbm(rng, x, y, p["roughness_cells"], 4, resolution=resolution)
  return height


FAMILIES = {
    "fbm": (_sample_fbm, build_fbm),
    "ridged": (_sample_ridged, build_ridged),
    "eroded": (_sample_eroded, build_eroded),
    "stamps": (_sample_stamps, build_stamps),
}
