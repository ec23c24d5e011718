"""Scenes of 1–5 objects and their orthographic views, fully determined by a seed.

A scene is a JSON-able dict (it goes verbatim into every sample record):

  {"scene": s, "scene_seed": [seed, s], "held_out": bool,
   "objects": [{"spec": <ShapeSource spec>, "radius": r, "rotation": R (3×3),
                "translation": t}, ...],
   "views": [{"direction": d, "up": u}, ...], "render_seed": int}

Object k is its unit-sphere-normalized shape mapped by x ↦ r·R·x + t, so it
lies inside the ball of radius r around t. Views look along `direction`
(unit, from the camera towards the scene) with image-up `up` ⟂ direction;
the orthographic frame is fitted to the posed geometry later
(:func:`frame_camera`), since it depends on the meshes.

Randomness: one numpy Generator per scene seeded with SeedSequence([seed, s]),
so scene s is the same whatever the sharding, the order or the number of
scenes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from data_gen import shapes as shapes_lib

MIN_OBJECTS, MAX_OBJECTS = 1, 5
# Object radii (the stage is the unit ball) and minimum centre spacing as a
# fraction of r_i + r_j; overlaps below that are re-drawn up to 50 times.
RADIUS_RANGE = (0.3, 0.7)
SPACING = 0.7
# Margin around the projected scene, as a fraction of its half-extent.
FRAME_MARGIN = 0.06


def scene_rng(seed: int, scene_index: int) -> np.random.Generator:
  """The generator of one scene, seeded by (seed, scene_index): independent of the other scenes."""
  return np.random.default_rng(np.random.SeedSequence([int(seed), int(scene_index)]))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
  """Uniform random rotation matrix [3, 3] (QR of a Gaussian matrix, sign-fixed)."""
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  if np.linalg.det(q) < 0:
    q[:, 0] = -q[:, 0]
  return q


def random_direction(rng: np.random.Generator) -> np.ndarray:
  """A uniform random unit vector [3] (a normalized Gaussian draw)."""
  d = rng.normal(size=3)
  return d / np.linalg.norm(d)


def make_scene(source: shapes_lib.ShapeSource, seed: int, scene_index: int, num_views: int,
               held_out: bool = False) -> dict[str, Any]:
  """Draws scene `scene_index`: objects, poses and view directions (no meshes built)."""
  rng = scene_rng(seed, scene_index)
  count = int(rng.integers(MIN_OBJECTS, MAX_OBJECTS + 1))
  objects, centres, radii = [], [], []
  for _ in range(count):
    spec = source.sample_spec(rng, held_out=held_out)
    radius = float(rng.uniform(*RADIUS_RANGE)) if count > 1 else 1.0
    for _ in range(50):
      centre = rng.uniform(-1.0, 1.0, 3) * (1.0 - radius) if count > 1 else np.zeros(3)
      if all(np.linalg.norm(centre - c) >= SPACING * (radius + r) for c, r in zip(centres, radii)):
        break
    centres.append(centre)
    radii.append(radius)
    objects.append({"spec": spec, "radius": radius, "rotation": random_rotation(rng).tolist(),
                    "translation": centre.tolist()})
  views = []
  for _ in range(num_views):
    direction = random_direction(rng)
    up = random_direction(rng)
    up = up - direction * np.dot(up, direction)
    while np.linalg.norm(up) < 1e-3:  # practically never; keeps the draw well-defined.
      up = random_direction(rng)
      up = up - direction * np.dot(up, direction)
    views.append({"direction": direction.tolist(), "up": (up / np.linalg.norm(up)).tolist()})
  return {"scene": int(scene_index), "scene_seed": [int(seed), int(scene_index)],
          "held_out": bool(held_out), "objects": objects, "views": views,
          "render_seed": int(rng.integers(2**31 - 1))}


def pose_vertices(vertices: np.ndarray, obj: dict[str, Any]) -> np.ndarray:
  """x ↦ r·R·x + t for vertices [V, 3] (and R·n for normals with r = 1, t = 0)."""
  rotation = np.asarray(obj["rotation"], np.float64)
  return obj["radius"] * vertices @ rotation.T + np.asarray(obj["translation"], np.float64)


def pose_normals(normals: np.ndarray, obj: dict[str, Any]) -> np.ndarray:
  """Normals [V, 3] rotated as the object's vertices are (R·n; no scale, no translation)."""
  return normals @ np.asarray(obj["rotation"], np.float64).T


def camera_axes(view: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """(right, up, forward) unit world vectors of a view.

  forward f = view direction (camera → scene), up u ⟂ f, right = f × u: the
  image column axis, as mitsuba's look_at lays out an orthographic film
  (checked by the sphere test).
  """
  forward = np.asarray(view["direction"], np.float64)
  forward = forward / np.linalg.norm(forward)
  up = np.asarray(view["up"], np.float64)
  up = up - forward * np.dot(up, forward)
  up = up / np.linalg.norm(up)
  return np.cross(forward, up), up, forward


def frame_camera(points: np.ndarray, view: dict[str, Any],
                 margin: float = FRAME_MARGIN) -> dict[str, Any]:
  """Fits a square orthographic frame around `points` [N, 3] seen along the view.

  Returns {"origin", "target", "up", "half_extent"}: the film covers
  [−e, e]² world units around `target` in the (right, up) plane, e = (1 +
  margin)·max half-range of the projected points; the camera sits beyond
  the points so nothing is clipped.
  """
  right, up, forward = camera_axes(view)
  u, v, w = points @ right, points @ up, points @ forward
  u_mid, v_mid = 0.5 * (u.min() + u.max()), 0.5 * (v.min() + v.max())
  half = (1.0 + margin) * 0.5 * max(u.max() - u.min(), v.max() - v.min(), 1e-6)
  target = u_mid * right + v_mid * up + 0.5 * (w.min() + w.max()) * forward
  distance = float(w.max() - w.min()) + 1.0
  origin = target - distance * forward
  return {"origin": origin.tolist(), "target": target.tolist(), "up": up.tolist(),
          "half_extent": float(half), "direction": forward.tolist()}
