"""The follow core's types (pure computation, standard library only).

- `Detection`: one detector box in pixels (x1, y1, x2, y2), its label, score and, once a tracker
  has seen it, its track id;
- `Measurement`: what the controller needs of one detection in one frame: the detection, the
  horizontal distance D_XY (m, None without a valid depth) and the bearing psi_r (rad, positive
  left of the image centre);
- `VelocityCommand`: what the safety supervisor hands to a drone adapter (m/s, rad/s);
- `Telemetry`: what a drone adapter reports;
- `iou`, `wrap_angle`: the two geometric helpers everything else uses.

Frames: the map frame is ENU as in ROS REP 103 (x East, y North, z up, yaw counter-clockwise from
East); the body frame is FLU (x forward, y left, z up). `depthnet.follow.frames` converts to and
from the autopilots' NED / FRD.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

FRAMES = ("map", "body")


@dataclass
class Detection:
    """One box (x1, y1, x2, y2) in pixels of the frame it was detected in."""

    box: tuple[float, float, float, float]
    label: str = "object"
    score: float | None = None
    track_id: int | None = None


class Measurement(NamedTuple):
    """One detection measured in one depth map (`depthnet.follow.measure.measure_boxes`).

    The first three fields are what the controller reads (a plain 3-tuple works as well):
    ``detection``; ``d_xy``, the horizontal distance D_XY (m; None without a valid depth);
    ``bearing``, psi_r in radians (positive left; None for a box outside the frame).
    ``distance``: the corrected read-out D_c along the camera ray; ``raw_distance``: the read-out
    before the correction; ``clipped``: the box clipped to the frame (None: outside it);
    ``note``: why the distance is None.
    """

    detection: Detection
    d_xy: float | None
    bearing: float | None
    distance: float | None = None
    raw_distance: float | None = None
    clipped: tuple[float, float, float, float] | None = None
    note: str | None = None


@dataclass(frozen=True)
class VelocityCommand:
    """A velocity setpoint: ``vx``, ``vy``, ``vz`` (m/s) and ``yaw_rate`` (rad/s, counter-clockwise
    positive) in ``frame`` ("map": ENU; "body": FLU). ``hold``: stop and hold position."""

    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    yaw_rate: float = 0.0
    frame: str = "map"
    hold: bool = False

    @property
    def speed(self) -> float:
        return math.sqrt(self.vx * self.vx + self.vy * self.vy + self.vz * self.vz)


HOLD = VelocityCommand(hold=True)


@dataclass(frozen=True)
class Telemetry:
    """A drone adapter's report. ``pose``: (x, y, z, yaw) in the map frame (ENU, rad) when the
    vehicle has a position estimate, else None; ``velocity``: (vx, vy, vz) ENU m/s or None;
    ``t``: when it was received (time.monotonic); ``link_alive``: heartbeats / state packets seen
    within the adapter's timeout."""

    t: float
    link_alive: bool
    pose: tuple[float, float, float, float] | None = None
    velocity: tuple[float, float, float] | None = None
    battery: float | None = None  # percent
    armed: bool | None = None
    in_air: bool | None = None
    mode: str | None = None


def wrap_angle(a: float) -> float:
    """An angle in radians wrapped to (-pi, pi]."""
    w = math.remainder(float(a), 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two (x1, y1, x2, y2) boxes; 0 for empty ones."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0
