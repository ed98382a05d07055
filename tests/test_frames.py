"""depthnet.follow.frames: ENU <-> NED, the yaw convention and FLU <-> FRD, both ways."""

import math

import pytest

from depthnet.follow.frames import (
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    yaw_map_to_ned,
    yaw_ned_to_map,
    yaw_rate_map_to_ned,
    yaw_rate_ned_to_map,
)


def test_enu_ned_axes():
    # one metre East, two North, three up = two North, one East, three *down* negative
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert ned_to_enu(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)
    for v in [(0.3, -1.2, 0.7), (-5.0, 0.0, -0.1)]:
        assert ned_to_enu(*enu_to_ned(*v)) == pytest.approx(v)
        assert enu_to_ned(*ned_to_enu(*v)) == pytest.approx(v)


@pytest.mark.parametrize(
    "yaw_ned, yaw_map",
    [
        (0.0, math.pi / 2),  # facing North: 90 deg CCW from East
        (math.pi / 2, 0.0),  # facing East
        (math.pi, -math.pi / 2),  # facing South
        (-math.pi / 2, math.pi),  # facing West
        (math.radians(30), math.radians(60)),
    ],
)
def test_yaw_convention(yaw_ned, yaw_map):
    assert yaw_ned_to_map(yaw_ned) == pytest.approx(yaw_map)
    assert yaw_map_to_ned(yaw_map) == pytest.approx(math.remainder(yaw_ned, 2 * math.pi))


def test_yaw_round_trip_wraps():
    for a in [-3.0, -1.0, 0.2, 2.9, 7.0]:
        back = yaw_map_to_ned(yaw_ned_to_map(a))
        assert math.cos(back - a) == pytest.approx(1.0)
        assert -math.pi < back <= math.pi


def test_yaw_rate_sign():
    # turning left (CCW seen from above) is a negative NED yaw rate
    assert yaw_rate_map_to_ned(0.5) == -0.5
    assert yaw_rate_ned_to_map(-0.5) == 0.5


def test_flu_frd():
    # forward 1, left 2, up 3 = forward 1, right -2, down -3
    assert flu_to_frd(1.0, 2.0, 3.0) == (1.0, -2.0, -3.0)
    assert frd_to_flu(1.0, -2.0, -3.0) == (1.0, 2.0, 3.0)


def test_velocity_heading_consistency():
    # a drone yawed to heading 90 deg NED (facing East) moving forward moves East: body FLU
    # (1, 0, 0) rotated by yaw_map into ENU must equal the NED forward direction converted
    yaw_ned = math.pi / 2
    yaw_map = yaw_ned_to_map(yaw_ned)
    enu = (math.cos(yaw_map), math.sin(yaw_map), 0.0)
    ned = (math.cos(yaw_ned), math.sin(yaw_ned), 0.0)
    assert ned_to_enu(*ned) == pytest.approx(enu, abs=1e-12)
