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

import functools
import math
from collections.abc import Sequence

import numpy as np

from depthnet.follow.measure import bearing_rad


def half_fov(width: int, focal: float) -> float:
    """Half the horizontal field of view (rad) of a ``width``-pixel image at ``focal`` px."""
    return bearing_rad((0.0, 0.0, 0.0, 0.0), width, focal)  # the bearing of the left edge


@functools.lru_cache(maxsize=8)
def _geometry(h: int, w: int, focal: float, pitch_rad: float):
    """Per image geometry, computed once per (size, focal, pitch): the pixel's ``right`` per unit
    depth (per column), ``forward`` and ``|down|`` per unit depth (per row) and its horizontal
    range per unit depth (H x W); read-only arrays."""
    xn = (np.arange(w, dtype=np.float64) - w / 2.0) / focal  # right
    yn = (np.arange(h, dtype=np.float64) - h / 2.0) / focal  # down
    # camera (right, down, forward) -> level (right, down, forward-horizontal) by the pitch
    forward = math.cos(pitch_rad) - yn * math.sin(pitch_rad)
    down = np.abs(yn * math.cos(pitch_rad) + math.sin(pitch_rad))
    reach = np.hypot(forward[:, None], xn[None, :])
    for a in (xn, forward, down, reach):
        a.setflags(write=False)
    return xn, forward, down, reach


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
    obstacle point within ``max_range`` (module docstring); sectors without one are left out.
    Each point is the pixel's depth times its ray (`_geometry`), so a frame costs a few
    element-wise passes over the map."""
    d = np.asarray(depth, dtype=np.float64)
    h, w = d.shape
    xn, forward, down, reach = _geometry(h, w, float(focal), math.radians(float(pitch_down_deg)))
    with np.errstate(invalid="ignore"):  # inf x 0 on the centre column / horizon row: NaN, not kept
        rng = d * reach
        ok = (d > 0) & (d * down[:, None] <= band) & (rng <= max_range) & (forward > 0)[:, None]
    for box in exclude:
        x1, y1, x2, y2 = (int(round(float(v))) for v in box)
        ok[max(0, y1) : max(0, y2), max(0, x1) : max(0, x2)] = False
    rng[~ok] = np.inf  # NaN and inf depths fail the tests above
    rows = np.argmin(rng, axis=0)  # nearest row per column
    cols = np.arange(w)
    near = rng[rows, cols]
    points = []
    for group in np.array_split(cols, max(1, min(int(sectors), w))):
        c = group[np.argmin(near[group])]
        if np.isfinite(near[c]):
            r = rows[c]
            points.append((d[r, c] * forward[r], -d[r, c] * xn[c]))
    return np.asarray(points, dtype=np.float64).reshape(-1, 2)


def to_map(points: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    """Body-frame points (FLU) seen from ``pose`` (x, y, yaw) as map-frame (ENU) points."""
    x, y, yaw = (float(v) for v in pose[:3])
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]], axis=1)
