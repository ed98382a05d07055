"""depthnet.drone.base: the last-guard clamp every adapter applies, the common options, the registry."""

import math

import pytest

from depthnet.drone import DRONES, open_drone
from depthnet.drone.base import clamp_command
from depthnet.follow.types import VelocityCommand


def test_clamp_keeps_the_direction_and_bounds_the_norm():
    c = clamp_command(VelocityCommand(3.0, 4.0, 0.0, 2.0, "map"), 0.5, math.radians(45))
    assert (c.vx, c.vy, c.vz) == pytest.approx((0.3, 0.4, 0.0)) and c.speed == pytest.approx(0.5)
    assert c.yaw_rate == pytest.approx(math.radians(45)) and c.frame == "map"
    slow = VelocityCommand(0.1, -0.2, 0.05, -0.3, "body")
    assert clamp_command(slow, 0.5, 1.0) == slow
    assert clamp_command(VelocityCommand(math.nan, math.inf, 0.0, math.nan), 0.5, 1.0).speed == 0.0
    assert clamp_command(VelocityCommand(yaw_rate=-9.0), 0.5, 1.0).yaw_rate == -1.0


def test_every_adapter_takes_the_common_options():
    lines = []
    for url in ("none", "udp://127.0.0.1:9", "mavlink:udpin:127.0.0.1:14550", "tello://"):
        drone = open_drone(url, setpoint_hz=10.0, max_speed=0.3, max_yaw_rate=0.5, log=lines.append)
        assert (drone.setpoint_hz, drone.max_speed, drone.max_yaw_rate) == (10.0, 0.3, 0.5)
        assert drone.command_timeout_s == 0.5  # five 10 Hz periods
    assert {"none", "udp", "mavlink", "tello"} <= set(DRONES)
    with pytest.raises(ValueError, match="max_speed"):
        open_drone("none", max_speed=-1.0)
    # the watchdog's default: five setpoint periods, at least 0.5 s; its own value checked
    assert open_drone("none", setpoint_hz=2.0).command_timeout_s == 2.5
    assert open_drone("none", setpoint_hz=50.0).command_timeout_s == 0.5
    assert open_drone("none", command_timeout_s=1.5).command_timeout_s == 1.5
    with pytest.raises(ValueError, match="command_timeout_s"):
        open_drone("none", command_timeout_s=0.0)
    with pytest.raises(ValueError, match="unknown drone scheme"):
        open_drone("px4://x")


def test_link_watch_logs_a_loss_and_a_return_once_each():
    from depthnet.drone.base import LinkWatch

    lines: list[str] = []
    w = LinkWatch("mavlink:x", 3.0, "HEARTBEAT", lines.append)
    assert w.update(0.0, None) is False and lines == []  # nothing heard yet: not a loss
    assert w.update(1.0, 0.5) is True
    assert w.update(4.0, 0.5) is False and w.update(4.5, 0.5) is False  # 3.5 s, 4 s silent
    assert w.losses == 1 and lines == [
        "mavlink:x: link lost: no HEARTBEAT for 3 s; nothing sent arrives, the vehicle's own failsafes act"
    ]
    assert w.update(6.0, 5.9) is True and lines[-1] == "mavlink:x: link back after 5.4 s without a HEARTBEAT"
    assert w.update(7.0, 6.9) is True and len(lines) == 2 and w.losses == 1
