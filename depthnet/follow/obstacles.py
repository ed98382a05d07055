"""Obstacles in a depth map, for the safety supervisor (numpy only).

`obstacle_points` turns one z-depth map into the nearest obstacle per bearing sector, as points on
the floor plane in the camera's body frame at capture (FLU: x forward, y left, metres from the
camera). An obstacle is a surface the drone could fly into: a pixel whose 3D point lies within
``band`` metres above or below the camera (the drone's own slab: the floor and the ceiling of a
room are not in the way), with a finite positive depth, outside the excluded boxes (the target's
own box: following a person is not flying into an obstacle). Geometry: a centred pinhole of focal
``focal`` px (principal point at W/2, H/2, as the bearing of `depthnet.follow.measure`) tilted
``pitch_down_deg`` below the horizon (positive looking down).

`half_fov` is the camera's horizontal half field of view: a motion whose bearing lies beyond it
goes where the camera cannot see (`depthnet.follow.safety`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from depthnet.follow.measure import bearing_rad


def half_fov(width: int, focal: float) -> float:
    """Half the horizontal field of view (rad) of a ``width``-pixel image at ``focal`` px."""
    return bearing_rad((0.0, 0.0, 0.0, 0.0), width, focal)  # the bearing of the left edge


def obstacle_points(
    depth: np.ndarray,
    focal: float,
    *,
    pitch_down_deg: float = 0.0,
    exclude: Sequence[Sequence[float]] = (),
    band: float = 0.5,
    max_range: float = 6.0,
    sectors: int = 32,
) -> np.ndarray:
    """(N, 2) body-frame points (x forward, y left): per sector of image columns the nearest
    obstacle point within ``max_range`` (module docstring); sectors without one are left out."""
    d = np.asarray(depth, dtype=np.float64)
    h, w = d.shape
    f = float(focal)
    th = math.radians(float(pitch_down_deg))
    xn = (np.arange(w, dtype=np.float64) - w / 2.0) / f  # right
    yn = (np.arange(h, dtype=np.float64) - h / 2.0) / f  # down
    # camera (right, down, forward) -> level (right, down, forward-horizontal) by the pitch
    forward = d * (math.cos(th) - yn[:, None] * math.sin(th))
    down = d * (yn[:, None] * math.cos(th) + math.sin(th))
    right = d * xn[None, :]
    rng = np.hypot(forward, right)
    ok = np.isfinite(d) & (d > 0) & (np.abs(down) <= band) & (rng <= max_range) & (forward > 0)
    for box in exclude:
        x1, y1, x2, y2 = (int(round(float(v))) for v in box)
        ok[max(0, y1) : max(0, y2), max(0, x1) : max(0, x2)] = False
    rng = np.where(ok, rng, np.inf)
    rows = np.argmin(rng, axis=0)  # nearest row per column
    cols = np.arange(w)
    near = rng[rows, cols]
    points = []
    for group in np.array_split(cols, max(1, min(int(sectors), w))):
        c = group[np.argmin(near[group])]
        if np.isfinite(near[c]):
            r = rows[c]
            points.append((forward[r, c], -right[r, c]))
    return np.asarray(points, dtype=np.float64).reshape(-1, 2)


def to_map(points: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    """Body-frame points (FLU) seen from ``pose`` (x, y, yaw) as map-frame (ENU) points."""
    x, y, yaw = (float(v) for v in pose[:3])
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]], axis=1)
