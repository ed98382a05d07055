"""Frame conversions between the project's frames and the autopilots' (pure, standard library only).

The project's map frame is ENU as in ROS REP 103 / MAVROS (x East, y North, z up; yaw
counter-clockwise from East) and its body frame FLU (x forward, y left, z up). MAVLink's local
frame is NED (x North, y East, z down; yaw clockwise from North) and its body frame FRD (x
forward, y right, z down). Each conversion is its own inverse (a swap or a sign flip), and every
adapter converts here, in this one tested place:

- position / velocity: ENU (x, y, z) <-> NED (y, x, -z);
- yaw: yaw_map = pi/2 - yaw_ned (and back, the same formula), wrapped to (-pi, pi];
- yaw rate about the vertical: map (CCW, about up) = -NED (CW, about down);
- body velocity: FLU (x, y, z) <-> FRD (x, -y, -z); the body yaw rate flips sign the same way.
"""

from __future__ import annotations

import math

from depthnet.follow.types import wrap_angle

__all__ = [
    "enu_to_ned",
    "flu_to_frd",
    "frd_to_flu",
    "ned_to_enu",
    "yaw_map_to_ned",
    "yaw_ned_to_map",
    "yaw_rate_map_to_ned",
    "yaw_rate_ned_to_map",
]


def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A position or velocity in ENU (East, North, up) as NED (North, East, down)."""
    return float(y), float(x), -float(z)


def ned_to_enu(n: float, e: float, d: float) -> tuple[float, float, float]:
    """A position or velocity in NED (North, East, down) as ENU (East, North, up)."""
    return float(e), float(n), -float(d)


def yaw_ned_to_map(yaw_ned: float) -> float:
    """A heading clockwise from North (MAVLink ATTITUDE.yaw) as the map's yaw, CCW from East."""
    return wrap_angle(math.pi / 2.0 - float(yaw_ned))


def yaw_map_to_ned(yaw_map: float) -> float:
    """The map's yaw (CCW from East) as a heading clockwise from North."""
    return wrap_angle(math.pi / 2.0 - float(yaw_map))


def yaw_rate_map_to_ned(rate: float) -> float:
    """A yaw rate CCW-positive (map, FLU) as MAVLink's CW-positive (NED, FRD)."""
    return -float(rate)


def yaw_rate_ned_to_map(rate: float) -> float:
    """A yaw rate CW-positive (NED, FRD) as the project's CCW-positive."""
    return -float(rate)


def flu_to_frd(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A body-frame vector forward-left-up as forward-right-down."""
    return float(x), -float(y), -float(z)


def frd_to_flu(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A body-frame vector forward-right-down as forward-left-up."""
    return float(x), -float(y), -float(z)
