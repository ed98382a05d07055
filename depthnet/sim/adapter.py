"""The simulated drone behind the adapter interface (`depthnet.drone.base`), URL scheme ``sim``.

`SimDrone` wraps the dynamics of `depthnet.sim.drone.Drone`: it accepts the supervisor's
`VelocityCommand` setpoints (map frame, ENU, or body frame, FLU: turned into the map frame with
the drone's yaw), reports `Telemetry` with the ENU pose (x, y, z, yaw) and velocity, and lands with
a modelled descent (``descent_speed``, then ``landed``). The simulator advances it explicitly
(`advance`): simulated time is not wall time. ``open_drone("sim")`` builds one over a default
room and drone (a stand-alone vehicle for tests of the ground station); the simulator builds its
own over the scenario's drone.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from depthnet.drone.base import DroneAdapter, register
from depthnet.follow.types import HOLD, Telemetry, VelocityCommand
from depthnet.sim.drone import Disturbance, DisturbanceConfig, Drone, DroneConfig


@register("sim")
class SimDrone(DroneAdapter):
    """A simulated vehicle (module docstring); ``drone``: the dynamics to fly (default: a drone at
    the default start of an 8 x 8 m room)."""

    frame = "map"

    def __init__(self, url: str = "sim", *, drone: Drone | None = None, **options: Any) -> None:
        super().__init__(url, **options)
        if drone is None:
            drone = Drone(
                DroneConfig(), (8.0, 8.0), Disturbance(DisturbanceConfig(), np.random.default_rng(0))
            )
        self.drone = drone
        self.t = 0.0
        self.sent = 0
        self.fastest = 0.0  # the fastest the drone moved, m/s (max_speed is the adapter's bound)
        self.wind = np.zeros(2)
        self.connected = False

    def connect(self, timeout_s: float = 5.0) -> None:
        self.connected = True

    def takeoff(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        self.drone.z = float(altitude_m)

    def send(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> None:
        with self.lock:
            self.last = cmd if cmd.hold else self.clamp(cmd)  # the adapter's last guard, as on a real link
            self.sent += 1

    def land(self, timeout_s: float = 30.0) -> None:
        self.drone.landing = True

    def hover(self) -> None:
        self.send(HOLD)

    def map_velocity(self, cmd: VelocityCommand) -> tuple[float, float]:
        if cmd.hold:
            return 0.0, 0.0
        if cmd.frame == "body":
            c, s = math.cos(self.drone.yaw), math.sin(self.drone.yaw)
            return c * cmd.vx - s * cmd.vy, s * cmd.vx + c * cmd.vy
        return cmd.vx, cmd.vy

    def advance(self, t: float, duration: float) -> np.ndarray:
        """Fly the latest setpoint from simulated time ``t`` for ``duration`` s; returns the mean
        disturbance velocity."""
        cmd = self.last
        self.wind = self.drone.fly(t, duration, self.map_velocity(cmd), 0.0 if cmd.hold else cmd.yaw_rate)
        self.fastest = max(self.fastest, self.drone.speed)
        self.t = t + duration
        return self.wind

    def telemetry(self) -> Telemetry:
        d = self.drone
        vx, vy = self.map_velocity(self.last)
        return Telemetry(
            t=self.t,
            link_alive=True,
            pose=(d.x, d.y, d.z, d.yaw),
            velocity=(
                vx + float(self.wind[0]),
                vy + float(self.wind[1]),
                -d.cfg.descent_speed if d.landing and not d.landed else 0.0,
            ),
            armed=not d.landed,
            in_air=not d.landed,
            mode="LAND" if d.landing else "OFFBOARD",
        )

    @property
    def landed(self) -> bool:
        return self.drone.landed

    def stats(self) -> dict[str, Any]:
        return {"setpoints_sent": self.sent, "landed": self.landed, "max_speed_m_s": round(self.fastest, 4)}
