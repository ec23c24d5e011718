"""Noise primitives for the height-map families (terrain.py, textures.py).

Coordinates are in map units: a square map of side R pixels covers [0, 1]²,
pixel (i, j) has its centre at (x, y) = ((j + ½)/R, (i + ½)/R) (x along
columns, y along rows). Features are sized in map units, so a family's
parameters describe the same surface at every resolution and only the detail
finer than a pixel is lost at small sizes.

Noise is evaluated on grids (separably, so a 1024² octave costs a few sparse
products); warped or rotated noise is made on a padded canvas and resampled
(`sample`). All functions are vectorized numpy (float32 where it is the bulk
of the work); randomness comes from an explicit ``np.random.Generator``, so a
map is a function of its parameters.
"""

from __future__ import annotations

import numpy as np


def grid(resolution: int, pad: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """(x [1, n], y [n, 1]) pixel-centre coordinates in map units, float32, n = R + 2·pad.

  pad > 0 extends the grid by `pad` pixels on every side (a canvas to resample
  from after warping or rotating, see `sample`).
  """
  t = (np.arange(-pad, resolution + pad, dtype=np.float32) + 0.5) / resolution
  return t[None, :], t[:, None]


def sample(field: np.ndarray, pad: int, resolution: int, x, y) -> np.ndarray:
  """Bilinear samples of a canvas `field` (made on grid(resolution, pad)) at map coordinates x, y."""
  import scipy.ndimage  # pylint: disable=g-import-not-at-top

  x, y = np.broadcast_arrays(np.asarray(x, np.float32), np.asarray(y, np.float32))
  coords = np.stack([y * resolution - 0.5 + pad, x * resolution - 0.5 + pad])
  return scipy.ndimage.map_coordinates(field, coords, order=1, mode="nearest").astype(np.float32)


def smoothstep(t):
  """3t² − 2t³ of t clipped to [0, 1]."""
  t = np.clip(t, 0.0, 1.0)
  return t * t * (3.0 - 2.0 * t)


def _fade(t):
  """Perlin's quintic 6t⁵ − 15t⁴ + 10t³ (C² across lattice cells)."""
  return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _corner_weights(t: np.ndarray, cells: float, offset: float):
  """1-D lattice weights of coordinates t [N]: two sparse [N, n] matrices (blend, blend × ramp).

  X = cells·t + offset, i = ⌊X⌋, f = X − i, u = fade(f): row k has u-weights
  (1 − u, u) at lattice columns (i, i + 1), and the same times the ramp (f, f − 1).
  """
  import scipy.sparse  # pylint: disable=g-import-not-at-top

  pos = np.asarray(t, np.float64).ravel() * cells + offset
  i = np.floor(pos).astype(np.int64)
  f = (pos - i).astype(np.float32)
  i -= i.min()
  u = _fade(f)
  rows = np.concatenate([np.arange(len(i))] * 2)
  cols = np.concatenate([i, i + 1])
  size = (len(i), int(i.max()) + 2)
  blend = scipy.sparse.csr_matrix((np.concatenate([1 - u, u]), (rows, cols)), size, dtype=np.float32)
  ramp = scipy.sparse.csr_matrix((np.concatenate([(1 - u) * f, u * (f - 1)]), (rows, cols)), size,
                                 dtype=np.float32)
  return blend, ramp


def gradient_noise(rng: np.random.Generator, x, y, cells: float) -> np.ndarray:
  """Perlin gradient noise n ∈ about [−1, 1] on a grid, `cells` lattice cells per map unit.

  x [1, W] and y [H, 1] are the grid's coordinates (any spacing: scale one to
  stretch the noise). Random unit gradients g on the lattice of
  (X, Y) = cells·(x, y) + a random offset; n is the quintic-faded blend of the
  corner ramps g·(P − corner), scaled by √2. The blend is separable, so
    n = √2 (B_y G_x R_xᵀ + R_y G_y B_xᵀ),
  with B, R the sparse blend and blend × ramp matrices of each axis and G_x, G_y
  the gradient components on the lattice: O(H·W) work, no gathers.

  Returns:
    [H, W] float32.
  """
  x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
  if x.ndim != 2 or x.shape[0] != 1 or y.ndim != 2 or y.shape[1] != 1:
    raise ValueError(f"gradient_noise wants grid coordinates x [1, W], y [H, 1]; got {x.shape}, {y.shape}")
  offset = rng.uniform(0.0, 1.0, 2)
  blend_x, ramp_x = _corner_weights(x[0], cells, offset[0])
  blend_y, ramp_y = _corner_weights(y[:, 0], cells, offset[1])
  angle = rng.uniform(0.0, 2.0 * np.pi, (blend_y.shape[1], blend_x.shape[1])).astype(np.float32)
  term_x = (blend_y @ np.cos(angle)) @ ramp_x.T  # dense [H, n] @ sparse [n, W]
  term_y = (ramp_y @ np.sin(angle)) @ blend_x.T
  # C order: a dense @ sparse product may come back in Fortran order, which
  # makes every later row/column slice of the map slow.
  return np.ascontiguousarray(np.float32(np.sqrt(2.0)) * (term_x + term_y), dtype=np.float32)


def octave_cells(base_cells: float, lacunarity: float, octaves: int, resolution: int) -> list[float]:
  """Lattice frequencies c_k = c₀·λᵏ, k < octaves, dropping those finer than 2 px per cell."""
  cells = [base_cells * lacunarity**k for k in range(int(octaves))]
  return [c for c in cells if c <= resolution / 2.0] or [min(base_cells, resolution / 2.0)]


def fbm(rng: np.random.Generator, x, y, base_cells: float, octaves: int, lacunarity: float = 2.0,
        gain: float = 0.5, resolution: int = 1 << 30) -> np.ndarray:
  """Fractional Brownian motion Σₖ gᵏ n_k(x, y), n_k gradient noise of c₀·λᵏ cells.

  Octaves finer than the pixel grid of `resolution` are skipped (they would
  alias). Normalized by Σₖ gᵏ so the range stays about [−1, 1].
  """
  total, norm = 0.0, 0.0
  for k, cells in enumerate(octave_cells(base_cells, lacunarity, octaves, resolution)):
    amplitude = gain**k
    total = total + amplitude * gradient_noise(rng, x, y, cells)
    norm += amplitude
  return (total / norm).astype(np.float32)


def ridged(rng: np.random.Generator, x, y, base_cells: float, octaves: int, lacunarity: float = 2.0,
           roughness: float = 0.9, offset: float = 1.0, gain: float = 2.0,
           resolution: int = 1 << 30) -> np.ndarray:
  """Musgrave's ridged multifractal: sharp crests where the noise crosses zero.

    s_k = (offset − |n_k|)² · w_k,   w_0 = 1,   w_{k+1} = clip(gain · s_k, 0, 1),
    h = Σₖ s_k · λ^(−k·roughness)

  The weight w makes fine octaves appear on the crests and fade in the valleys,
  as on eroded mountains.
  """
  total, weight = 0.0, 1.0
  for k, cells in enumerate(octave_cells(base_cells, lacunarity, octaves, resolution)):
    signal = (offset - np.abs(gradient_noise(rng, x, y, cells))) ** 2 * weight
    weight = np.clip(signal * gain, 0.0, 1.0)
    total = total + signal * np.float32(lacunarity ** (-k * roughness))
  return np.asarray(total, np.float32)
