"""Planar drone dynamics for the closed-loop simulation: first-order lags with rate limits.

State: position (x, y) in the simulation frame (metres) and yaw psi (radians, from +x towards
+y, the controller's convention); the camera rides at a fixed ``height`` with a fixed
``pitch_down_deg``. Between control steps the drone follows the latest command
(``p_c``, ``psi_c`` of `depthnet.follow.controller.Command`) as an autopilot with first-order
responses would::

    v      = clip((p_c - p) / tau_pos, max_speed) + w(t)        (w: the disturbance velocity)
    dpsi/dt = clip(wrap(psi_c - psi) / tau_yaw, max_yaw_rate)

integrated with explicit Euler steps of at most ``physics_dt_s``; the walls stop the drone
``wall_margin`` metres short of them. The closed loop flies velocity setpoints instead (`Drone.fly`,
through `depthnet.sim.adapter.SimDrone`): the safety supervisor's velocity law
(`depthnet.follow.safety`) is the position loop, and the autopilot tracks the velocity within its
own ``max_speed`` / ``max_yaw_rate_deg``, the disturbance added, the walls as above. A landing
descends at ``descent_speed`` (m/s) to the floor: the camera's altitude ``z`` falls from
``height`` to 0, and the drone is ``landed``. The lag does not reject a disturbance: a constant push w
leaves the drone ``tau_pos * w`` off its command (while the speed limit is not reached).

Disturbances, standing in for the ground effect to which the network's paper ascribes the
oscillation of its flight experiment [Part 2 §3]:

- ``none``;
- ``push``: a constant velocity ``push`` (m/s) from ``start_s`` on;
- ``gusts``: random gusts, per axis an Ornstein-Uhlenbeck velocity of stationary standard
  deviation ``gust_sigma`` (m/s) and correlation time ``gust_tau_s`` (exact discretisation,
  seeded: reproducible), zero-mean, so the drone wanders around its equilibrium.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from depthnet.follow.types import wrap_angle

DISTURBANCES = ("none", "push", "gusts")


@dataclass
class DroneConfig:
    """Start pose, camera mounting and the response of the autopilot."""

    start: tuple[float, float] = (2.5, 2.5)
    yaw_deg: float = 0.0
    height: float = 1.0  # m, camera above the floor
    pitch_down_deg: float = -10.0  # camera tilt below the horizon (tilted up)
    tau_pos_s: float = 0.5
    tau_yaw_s: float = 0.3
    max_speed: float = 0.8  # m/s
    max_yaw_rate_deg: float = 90.0  # deg/s
    wall_margin: float = 0.3  # m
    descent_speed: float = 0.5  # m/s when landing
    # intervals [t0, t1) s in which the odometry gives no pose (an EKF that lost its position):
    # the ground-station logic gets None for the pose (map frame), the drone flies on physically
    odometry_gaps: list[tuple[float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.start = tuple(float(v) for v in self.start)
        try:
            gaps = [(float(a), float(b)) for a, b in self.odometry_gaps]
        except (TypeError, ValueError):
            gaps = None
        if gaps is None or any(not a < b for a, b in gaps):
            raise ValueError(
                f"drone.odometry_gaps: a list of [t0, t1] with t0 < t1 (s), got {self.odometry_gaps!r}"
            )
        self.odometry_gaps = gaps
        for name in ("tau_pos_s", "tau_yaw_s", "max_speed", "max_yaw_rate_deg", "height", "descent_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"drone.{name} must be positive, got {getattr(self, name)}")

    def odometry_lost(self, t: float) -> bool:
        """Whether ``t`` lies in one of ``odometry_gaps``."""
        return any(a <= t < b for a, b in self.odometry_gaps)


@dataclass
class DisturbanceConfig:
    kind: str = "none"  # DISTURBANCES
    push: tuple[float, float] = (0.0, 0.0)  # m/s, kind=push
    gust_sigma: float = 0.15  # m/s, kind=gusts
    gust_tau_s: float = 1.0  # s, kind=gusts
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCES:
            raise ValueError(f"disturbance.kind must be one of {DISTURBANCES}, got {self.kind!r}")
        self.push = tuple(float(v) for v in self.push)
        if self.gust_sigma < 0 or self.gust_tau_s <= 0:
            raise ValueError("disturbance.gust_sigma must be >= 0 and gust_tau_s > 0")


class Disturbance:
    """The disturbance velocity w(t) (m/s, simulation frame)."""

    def __init__(self, cfg: DisturbanceConfig, rng: np.random.Generator) -> None:
        self.cfg, self.rng = cfg, rng
        self.w = np.zeros(2)
        if cfg.kind == "gusts":  # start in the stationary distribution
            self.w = rng.normal(0.0, cfg.gust_sigma, 2)

    def advance(self, t: float, dt: float) -> np.ndarray:
        """w over [t, t + dt)."""
        cfg = self.cfg
        if cfg.kind == "none" or t < cfg.start_s:
            return np.zeros(2)
        if cfg.kind == "push":
            return np.asarray(cfg.push, dtype=np.float64)
        a = math.exp(-dt / cfg.gust_tau_s)
        self.w = a * self.w + cfg.gust_sigma * math.sqrt(1.0 - a * a) * self.rng.normal(0.0, 1.0, 2)
        return self.w.copy()


class Drone:
    """The drone's planar state and its response to commands (see the module docstring)."""

    def __init__(
        self,
        cfg: DroneConfig,
        room_size: tuple[float, float],
        disturbance: Disturbance,
        physics_dt_s: float = 0.01,
    ) -> None:
        self.cfg, self.disturbance = cfg, disturbance
        self.bounds = (
            (cfg.wall_margin, room_size[0] - cfg.wall_margin),
            (cfg.wall_margin, room_size[1] - cfg.wall_margin),
        )
        if not all(lo < v < hi for v, (lo, hi) in zip(cfg.start, self.bounds)):
            raise ValueError(f"drone.start {cfg.start} is not inside the room (margin {cfg.wall_margin} m)")
        if not physics_dt_s > 0:
            raise ValueError(f"physics_dt_s must be positive, got {physics_dt_s}")
        self.physics_dt = float(physics_dt_s)
        self.x, self.y = cfg.start
        self.yaw = math.radians(cfg.yaw_deg)
        self.wind = np.zeros(2)  # the disturbance velocity of the last physics step
        self.z = float(cfg.height)  # camera altitude above the floor
        self.landing = False
        self.speed = 0.0  # horizontal ground speed of the last physics step (m/s)

    @property
    def landed(self) -> bool:
        return self.landing and self.z <= 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw in radians): what the controller gets as p_d, psi_d."""
        return self.x, self.y, self.yaw

    def advance(self, t: float, duration: float, p_c, psi_c: float) -> np.ndarray:
        """Follow the commands (p_c, psi_c) from time ``t`` for ``duration`` seconds; returns the
        mean disturbance velocity over that time."""
        cfg = self.cfg
        n = max(1, math.ceil(duration / self.physics_dt - 1e-9))
        dt = duration / n
        max_rate = math.radians(cfg.max_yaw_rate_deg)
        wind_sum = np.zeros(2)
        for i in range(n):
            vx, vy = (p_c[0] - self.x) / cfg.tau_pos_s, (p_c[1] - self.y) / cfg.tau_pos_s
            speed = math.hypot(vx, vy)
            if speed > cfg.max_speed:
                vx, vy = vx * cfg.max_speed / speed, vy * cfg.max_speed / speed
            self.wind = self.disturbance.advance(t + i * dt, dt)
            wind_sum += self.wind
            self.x = min(max(self.x + (vx + self.wind[0]) * dt, self.bounds[0][0]), self.bounds[0][1])
            self.y = min(max(self.y + (vy + self.wind[1]) * dt, self.bounds[1][0]), self.bounds[1][1])
            rate = min(max(wrap_angle(psi_c - self.yaw) / cfg.tau_yaw_s, -max_rate), max_rate)
            self.yaw = wrap_angle(self.yaw + rate * dt)
        return wind_sum / n

    def fly(self, t: float, duration: float, velocity, yaw_rate: float) -> np.ndarray:
        """Fly the map-frame velocity (vx, vy) m/s and ``yaw_rate`` rad/s from time ``t`` for
        ``duration`` seconds (clipped to the drone's limits; while landing: descend, no horizontal
        command); returns the mean disturbance velocity (zero on the floor)."""
        cfg = self.cfg
        n = max(1, math.ceil(duration / self.physics_dt - 1e-9))
        dt = duration / n
        vx, vy = (0.0, 0.0) if self.landing else (float(velocity[0]), float(velocity[1]))
        speed = math.hypot(vx, vy)
        if speed > cfg.max_speed:
            vx, vy = vx * cfg.max_speed / speed, vy * cfg.max_speed / speed
        max_rate = math.radians(cfg.max_yaw_rate_deg)
        rate = 0.0 if self.landing else min(max(float(yaw_rate), -max_rate), max_rate)
        wind_sum = np.zeros(2)
        for i in range(n):
            if self.landed:
                self.wind = np.zeros(2)
                self.speed = 0.0
                continue
            self.wind = self.disturbance.advance(t + i * dt, dt)
            wind_sum += self.wind
            x0, y0 = self.x, self.y
            self.x = min(max(self.x + (vx + self.wind[0]) * dt, self.bounds[0][0]), self.bounds[0][1])
            self.y = min(max(self.y + (vy + self.wind[1]) * dt, self.bounds[1][0]), self.bounds[1][1])
            self.speed = math.hypot(self.x - x0, self.y - y0) / dt
            self.yaw = wrap_angle(self.yaw + rate * dt)
            if self.landing:
                self.z = max(0.0, self.z - cfg.descent_speed * dt)
        return wind_sum / n
