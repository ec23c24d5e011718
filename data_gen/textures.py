"""Relief-texture height maps (displacement patterns), float heights written directly.

Families (``FAMILIES``: name → (sample_params, build), as in terrain.py):

  panels  a layout of rectangular panels (columns, each cut into rows) with
          grooves between them, bevelled edges (linear, smooth or round),
          optional inset or raised centres, slight per-panel height changes;
  rivets  plates with shallow seams and rows of domed rivets along their edges
          (and sometimes across them);
  stone   Voronoi cobbles or flagstones: rounded or flat tops, per-stone height
          and tilt, mortar gaps, surface roughness;
  wood    growth rings of a plank (the cut through a log gives arches and
          stripes), warped by noise, with raised latewood, fibres along the
          grain and optional plank seams.

Half of the maps lie on a smooth undulating base (`with_undulation`).
Heights are in arbitrary units; sizes in map units ([0, 1]², noise.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from data_gen import noise
from data_gen import terrain

BEVEL_SHAPES = ("linear", "smooth", "round")


def bevel(t, shape: str):
  """Edge profile over t = distance from the groove / bevel width: 0 at t ≤ 0, 1 at t ≥ 1."""
  t = np.clip(t, 0.0, 1.0)
  if shape == "linear":
    return t
  if shape == "smooth":
    return noise.smoothstep(t)
  if shape == "round":  # a quarter circle: a rounded (filleted) edge.
    return np.sqrt(1.0 - (1.0 - t) ** 2)
  raise ValueError(f"unknown bevel shape {shape!r}; use one of {BEVEL_SHAPES}")


def _cuts(rng: np.random.Generator, count: int, jitter: float) -> list[float]:
  """0 = c₀ < c₁ < … < c_count = 1: equal spacing jittered by ±jitter/2 of a cell."""
  inner = (np.arange(1, count) + rng.uniform(-0.5, 0.5, count - 1) * jitter) / count
  return [0.0, *sorted(float(c) for c in inner), 1.0]


def _layout(rng: np.random.Generator, max_columns: int, max_rows: int) -> list[list[float]]:
  """Columns (x cuts) and, per column, row cuts: [[x0, x1, y cuts...], ...] (a 'brick' layout)."""
  columns = _cuts(rng, int(rng.integers(1, max_columns + 1)), float(rng.uniform(0, 0.8)))
  rows_per = int(rng.integers(1, max_rows + 1))
  return [[a, b, *_cuts(rng, rows_per, float(rng.uniform(0, 0.8)))] for a, b in zip(columns, columns[1:])]


def _rectangles(layout):
  """(x0, x1, y0, y1) of every panel of a layout."""
  for column in layout:
    x0, x1, ys = column[0], column[1], column[2:]
    for y0, y1 in zip(ys, ys[1:]):
      yield x0, x1, y0, y1


def _slices(resolution: int, lo: float, hi: float) -> slice:
  return slice(int(round(lo * resolution)), int(round(hi * resolution)))


def _edge_distance(x, y, rect):
  """Distance (map units) from each pixel to the nearest side of a rectangle (inside)."""
  x0, x1, y0, y1 = rect
  return np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y))


# ----------------------------------------------------------------------------
# Panels


def _sample_panels(rng, resolution):
  z = terrain.zoom(resolution)
  return {"noise_seed": terrain.random_seed(rng), "layout": _layout(rng, 6, 6),
          "groove": terrain.log_uniform(rng, 0.002 / z, 0.02),
          "bevel": terrain.log_uniform(rng, 0.004 / z, 0.06),
          "bevel_shape": BEVEL_SHAPES[int(rng.integers(len(BEVEL_SHAPES)))],
          "height_jitter": float(rng.uniform(0.0, 0.3)),
          "inset": float(rng.uniform(0.03, 0.15)) if rng.random() < 0.5 else 0.0,
          "inset_depth": float(rng.uniform(-0.5, 0.5)), "pillow": float(rng.uniform(0.0, 0.3)),
          "wear": float(rng.uniform(0.0, 0.03))}


def build_panels(p: dict[str, Any], resolution: int) -> np.ndarray:
  """Per panel i of distance d to its sides: h = hᵢ·bevel((d − groove)/bevel_width)
  + inset_depth·bevel((d − inset)/bevel_width) + pillow·(d/d_max)^½, plus fbm wear."""
  rng = np.random.default_rng(p["noise_seed"])
  x, y = noise.grid(resolution)
  height = np.zeros((resolution, resolution), np.float32)
  for rect in _rectangles(p["layout"]):
    rows, cols = _slices(resolution, rect[2], rect[3]), _slices(resolution, rect[0], rect[1])
    d = _edge_distance(x[:, cols], y[rows], rect)
    level = 1.0 + p["height_jitter"] * rng.uniform(-1.0, 1.0)
    h = level * bevel((d - p["groove"]) / p["bevel"], p["bevel_shape"])
    if p["inset"] > 0:
      h = h + p["inset_depth"] * bevel((d - p["inset"]) / p["bevel"], p["bevel_shape"])
    if p["pillow"] > 0 and d.size:
      h = h + p["pillow"] * np.sqrt(np.clip(d / max(float(d.max()), 1e-6), 0.0, 1.0))
    height[rows, cols] = h
  if p["wear"] > 0:
    height += p["wear"] * noise.fbm(rng, x, y, 24.0, 4, resolution=resolution)
  return height


# ----------------------------------------------------------------------------
# Rivets


def _sample_rivets(rng, resolution):
  z = terrain.zoom(resolution)
  radius = terrain.log_uniform(rng, 0.006 / z, 0.03)
  return {"noise_seed": terrain.random_seed(rng), "layout": _layout(rng, 3, 3),
          "seam": terrain.log_uniform(rng, 0.001 / z, 0.008),
          "plate_bevel": terrain.log_uniform(rng, 0.002 / z, 0.02),
          "plate_jitter": float(rng.uniform(0.0, 0.4)), "radius": radius,
          "spacing": float(radius * rng.uniform(2.5, 6.0)), "margin": float(radius * rng.uniform(1.5, 3.0)),
          "dome": float(rng.uniform(0.5, 3.0)), "dome_power": float(rng.uniform(0.3, 1.0)),
          "cross_rows": int(rng.integers(0, 3)), "roughness": float(rng.uniform(0.0, 0.1))}


def _rivet_row(x, y, start, end, spacing, radius, power):
  """Max over rivets at start + k·spacing·(end − start)/|end − start| of (1 − (r/radius)²)^power.

  x [1, w], y [h, 1] coordinates of the window; start, end (x, y) of the row.
  """
  start, end = np.asarray(start, np.float32), np.asarray(end, np.float32)
  length = float(np.linalg.norm(end - start))
  count = int(length // spacing) + 1
  if length <= 0 or count < 1:
    return np.zeros(np.broadcast_shapes(x.shape, y.shape), np.float32)
  direction = (end - start) / length
  first = start + direction * 0.5 * (length - (count - 1) * spacing)
  along = (x - first[0]) * direction[0] + (y - first[1]) * direction[1]
  across = -(x - first[0]) * direction[1] + (y - first[1]) * direction[0]
  k = np.clip(np.round(along / spacing), 0, count - 1)
  r2 = ((along - k * spacing) ** 2 + across**2) / radius**2
  return np.clip(1.0 - r2, 0.0, 1.0) ** power


def build_rivets(p: dict[str, Any], resolution: int) -> np.ndarray:
  """Plates (bevelled, jittered levels) + dome·max over rivet rows of (1 − (r/radius)²)^power.

  Rows run parallel to each plate's sides at `margin` inside them, plus
  `cross_rows` rows across the plate.
  """
  rng = np.random.default_rng(p["noise_seed"])
  x, y = noise.grid(resolution)
  height = np.zeros((resolution, resolution), np.float32)
  radius, margin, spacing = p["radius"], p["margin"], p["spacing"]
  for rect in _rectangles(p["layout"]):
    x0, x1, y0, y1 = rect
    rows, cols = _slices(resolution, y0, y1), _slices(resolution, x0, x1)
    xs, ys = x[:, cols], y[rows]
    d = _edge_distance(xs, ys, rect)
    plate = (1.0 + p["plate_jitter"] * rng.uniform(-1.0, 1.0)) * bevel((d - p["seam"]) / p["plate_bevel"],
                                                                      "smooth")
    a0, a1, b0, b1 = x0 + margin, x1 - margin, y0 + margin, y1 - margin
    lines = [((a0, b0), (a1, b0)), ((a0, b1), (a1, b1)), ((a0, b0), (a0, b1)), ((a1, b0), (a1, b1))]
    for k in range(p["cross_rows"]):
      t = b0 + (k + 1) / (p["cross_rows"] + 1) * (b1 - b0)
      lines.append(((a0, t), (a1, t)))
    domes = np.zeros_like(plate)
    if a1 > a0 and b1 > b0:
      for start, end in lines:
        domes = np.maximum(domes, _rivet_row(xs, ys, start, end, spacing, radius, p["dome_power"]))
    height[rows, cols] = plate + p["dome"] * radius / 0.02 * 0.1 * domes
  if p["roughness"] > 0:
    height += p["roughness"] * 0.1 * noise.fbm(rng, x, y, 32.0, 4, resolution=resolution)
  return height


# ----------------------------------------------------------------------------
# Stone


def _sample_stone(rng, resolution):
  kind = "cobble" if rng.random() < 0.5 else "flagstone"
  return {"noise_seed": terrain.random_seed(rng), "kind": kind,
          "cells": terrain.log_uniform(rng, 3.0, 16.0 * terrain.zoom(resolution)),
          "jitter": float(rng.uniform(0.5, 1.0)), "stretch": float(rng.uniform(1.0, 1.8)),
          "angle": float(rng.uniform(0, np.pi)),
          "mortar": float(rng.uniform(0.02, 0.12)),
          "rounding": float(rng.uniform(0.15, 0.45) if kind == "cobble" else rng.uniform(0.03, 0.2)),
          "height_jitter": float(rng.uniform(0.0, 0.4)), "tilt": float(rng.uniform(0.0, 0.5)),
          "warp": float(rng.uniform(0.0, 0.15)), "roughness": float(rng.uniform(0.0, 0.06))}


def voronoi(x, y, cells: float, jitter: float, rng: np.random.Generator):
  """Nearest seed of a jittered grid, with the distance to its Voronoi border.

  Seeds: one per cell of a cells × cells grid (in the coordinates x, y),
  displaced by U[−jitter/2, jitter/2] cells. The border distance to the
  nearest seed a is minₖ ((p − (a + bₖ)/2)·(bₖ − a))/|bₖ − a| over the other
  seeds bₖ of the 3 × 3 neighbourhood (exact for the cell's own border).

  Returns:
    (seed index [H, W] int64 (into a (n+2)² table), border distance [H, W] in
    cell units, offset (p − a) [2, H, W] in cell units).
  """
  x, y = np.broadcast_arrays(np.asarray(x, np.float32) * cells, np.asarray(y, np.float32) * cells)
  lo = int(np.floor(min(float(x.min()), float(y.min())))) - 1
  n = int(np.ceil(max(float(x.max()), float(y.max())))) - lo + 2
  seeds = (np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="xy"), -1).astype(np.float32)
           + 0.5 + rng.uniform(-0.5, 0.5, (n, n, 2)).astype(np.float32) * jitter)  # [row, col, (x, y)]
  ci = np.floor(y).astype(np.int64) - lo
  cj = np.floor(x).astype(np.int64) - lo
  candidates = []
  for di in (-1, 0, 1):
    for dj in (-1, 0, 1):
      i, j = np.clip(ci + di, 0, n - 1), np.clip(cj + dj, 0, n - 1)
      candidates.append((i, j, seeds[i, j, 0] + lo, seeds[i, j, 1] + lo))
  dist2 = np.stack([(sx - x) ** 2 + (sy - y) ** 2 for _, _, sx, sy in candidates])
  nearest = np.argmin(dist2, axis=0)
  pick = lambda k: np.choose(nearest, [c[k] for c in candidates])  # noqa: E731
  ai, aj, ax, ay = pick(0), pick(1), pick(2), pick(3)
  border = np.full(x.shape, np.inf, np.float32)
  for k, (_, _, bx, by) in enumerate(candidates):
    ex, ey = bx - ax, by - ay
    length = np.sqrt(ex * ex + ey * ey)
    dist = ((x - 0.5 * (ax + bx)) * ex + (y - 0.5 * (ay + by)) * ey) / np.maximum(length, 1e-6)
    border = np.where((nearest != k) & (length > 1e-6), np.minimum(border, -dist), border)
  return ai * n + aj, border, np.stack([x - ax, y - ay])


def build_stone(p: dict[str, Any], resolution: int) -> np.ndarray:
  """Per stone i: hᵢ + tiltᵢ·offset, times bevel((border − mortar/2)/rounding) ('round' profile),
  over a mortar bed at 0 with roughness; coordinates rotated, stretched and warped."""
  rng = np.random.default_rng(p["noise_seed"])
  x, y = noise.grid(resolution)
  c, s = np.cos(p["angle"]), np.sin(p["angle"])
  u = (c * (x - 0.5) + s * (y - 0.5)) / p["stretch"] + 0.5
  v = -s * (x - 0.5) + c * (y - 0.5) + 0.5
  if p["warp"] > 0:
    u = u + p["warp"] / p["cells"] * noise.fbm(rng, x, y, p["cells"] * 1.5, 3, resolution=resolution)
    v = v + p["warp"] / p["cells"] * noise.fbm(rng, x, y, p["cells"] * 1.5, 3, resolution=resolution)
  index, border, offset = voronoi(u, v, p["cells"], p["jitter"], rng)
  table = int(index.max()) + 1
  level = 1.0 + p["height_jitter"] * rng.uniform(-1.0, 1.0, table).astype(np.float32)
  tilt = p["tilt"] * rng.uniform(-1.0, 1.0, (2, table)).astype(np.float32)
  top = level[index] + 0.3 * (tilt[0][index] * offset[0] + tilt[1][index] * offset[1])
  profile = bevel((border - 0.5 * p["mortar"]) / p["rounding"], "round")
  height = top * profile
  if p["roughness"] > 0:
    height += p["roughness"] * noise.fbm(rng, x, y, p["cells"] * 6.0, 4, resolution=resolution)
  return height.astype(np.float32)


# ----------------------------------------------------------------------------
# Wood


def _sample_wood(rng, resolution):
  z = terrain.zoom(resolution)
  return {"noise_seed": terrain.random_seed(rng),
          "angle": float(rng.uniform(0, np.pi)), "rings": terrain.log_uniform(rng, 4.0, 30.0 * z),
          "pith": float(rng.uniform(-0.3, 1.3)), "depth": float(rng.uniform(0.05, 0.6)),
          "cone": float(rng.uniform(-0.3, 0.3)), "warp": float(rng.uniform(0.0, 0.08)),
          "latewood": float(rng.uniform(0.1, 0.5)), "sharpness": float(rng.uniform(1.0, 4.0)),
          "fibre": float(rng.uniform(0.0, 0.3)), "fibre_cells": terrain.log_uniform(rng, 40.0, 160.0 * z),
          "planks": int(rng.integers(0, 5)), "seam": terrain.log_uniform(rng, 0.003 / z, 0.015),
          "seam_bevel": terrain.log_uniform(rng, 0.003 / z, 0.03)}


def build_wood(p: dict[str, Any], resolution: int) -> np.ndarray:
  """Growth rings of a plank: radius ρ = √((v − pith)² + (depth + cone·u)²) from the log's axis
  (u along the grain, v across), warped by fbm; ring phase f = frac(rings·ρ);
  h = (1 − l)·smoothstep(sin πf) + l·(½ + ½ cos 2π(f − 0.85))^sharpness (a raised latewood
  ridge late in each ring; periodic, so continuous) + fibres + plank seams."""
  rng = np.random.default_rng(p["noise_seed"])
  x, y = noise.grid(resolution)
  c, s = np.cos(p["angle"]), np.sin(p["angle"])
  u = c * (x - 0.5) + s * (y - 0.5) + 0.5
  v = -s * (x - 0.5) + c * (y - 0.5) + 0.5
  # Noise stretched along the grain: made in (u, v) on a canvas that covers the
  # rotated map (|u − ½|, |v − ½| ≤ ½√2), then resampled.
  pad = int(np.ceil((np.sqrt(0.5) - 0.5) * resolution)) + 1
  cu, cv = noise.grid(resolution, pad)
  along = lambda scale, cells, octaves: noise.sample(  # noqa: E731
      noise.fbm(rng, cu * scale, cv, cells, octaves, resolution=resolution), pad, resolution, u, v)
  warp = along(0.25, 4.0, 4)
  rho = np.sqrt((v - p["pith"]) ** 2 + (p["depth"] + p["cone"] * (u - 0.5)) ** 2) + p["warp"] * warp
  phase = np.mod(rho * p["rings"], 1.0)
  earlywood = noise.smoothstep(np.sin(np.pi * phase))
  latewood = (0.5 + 0.5 * np.cos(2.0 * np.pi * (phase - 0.85))) ** p["sharpness"]
  height = (1.0 - p["latewood"]) * earlywood + p["latewood"] * latewood
  if p["fibre"] > 0:
    height += p["fibre"] * along(0.1, p["fibre_cells"], 3)
  if p["planks"]:
    width = 1.0 / p["planks"]
    d = np.abs(np.mod(v + 0.5 * width, width) - 0.5 * width)  # distance to the nearest seam
    height = height + 2.0 * bevel((d - p["seam"]) / p["seam_bevel"], "smooth")
  return height.astype(np.float32)


# ----------------------------------------------------------------------------
# Undulation: a texture on a gently curved surface


def with_undulation(sample, build):
  """A family whose maps add a smooth fbm base of amplitude a (half the time a = 0).

  A texture's own relief then spans only part of the gray range, as on a
  displaced curved surface, which spreads its slopes over a realistic range.
  """

  def sample_with(rng, resolution):
    params = sample(rng, resolution)
    params["undulation"] = {"amplitude": float(rng.uniform(0.0, 4.0)) if rng.random() < 0.5 else 0.0,
                            "cells": float(rng.uniform(0.5, 2.5)), "noise_seed": terrain.random_seed(rng)}
    return params

  def build_with(params, resolution):
    height = build(params, resolution)
    base = params["undulation"]
    if base["amplitude"] > 0:
      x, y = noise.grid(resolution)
      height = height + base["amplitude"] * noise.fbm(np.random.default_rng(base["noise_seed"]), x, y,
                                                      base["cells"], 3, resolution=resolution)
    return height

  return sample_with, build_with


FAMILIES = {
    "panels": with_undulation(_sample_panels, build_panels),
    "rivets": with_undulation(_sample_rivets, build_rivets),
    "stone": with_undulation(_sample_stone, build_stone),
    "wood": with_undulation(_sample_wood, build_wood),
}
