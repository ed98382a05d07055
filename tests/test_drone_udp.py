"""The udp:// adapter: the controller's command datagram with the clamped velocity fields added,
read back on a plain socket."""

import json
import socket

import pytest

from depthnet.drone import open_drone
from depthnet.follow.types import VelocityCommand


def test_sends_the_command_with_velocity_fields():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        url = f"udp://127.0.0.1:{rx.getsockname()[1]}"
        drone = open_drone(url, max_speed=0.5)
        drone.connect()
        try:
            drone.send(
                VelocityCommand(3.0, 4.0, 0.0, 0.1, "map"), {"schema": "x", "mode": "TRACK", "frame": 7}
            )
            got = json.loads(rx.recv(65536))
            assert got["mode"] == "TRACK" and got["schema"] == "x" and got["v_frame"] == "map"
            assert (got["vx"], got["vy"]) == pytest.approx((0.3, 0.4)) and got["yaw_rate"] == 0.1
            assert got["v_hold"] is False and got["frame"] == 7  # the video frame's index kept
            drone.land()
            got = json.loads(rx.recv(65536))
            assert got["action"] == "land" and got["v_hold"] is True and got["vx"] == 0.0
            assert drone.stats()["setpoints_sent"] == 2
        finally:
            drone.close()


@pytest.mark.parametrize("url", ["udp://127.0.0.1", "udp://:5", "udp://127.0.0.1:0"])
def test_malformed(url):
    with pytest.raises(ValueError, match="--drone"):
        open_drone(url)
