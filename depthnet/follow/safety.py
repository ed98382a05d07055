"""The safety supervisor between the tracking controller and a drone adapter (pure computation).

The controller (`depthnet.follow.controller`) proposes a position and yaw setpoint per frame; the
supervisor makes it safe and turns it into velocity setpoints at the adapter's rate. Two calls:

- `Supervisor.supervise` once per frame (a fresh measurement): the controller's command, the pose
  (map frame; None in the body frame), the obstacles seen in that frame's depth
  (`depthnet.follow.obstacles`) and the camera's half field of view -> a `Setpoint` (a position
  and yaw to fly to, or the action ``land``);
- `Supervisor.velocity` at the setpoint rate (the ground station's sender thread, the simulator's
  setpoint ticks) with the latest pose -> a `Tick`: ``fly`` with a `VelocityCommand`, ``hold`` or
  ``land``. The velocity law, with p' the supervised position setpoint and psi' its yaw::

      v        = clip((p' - p) / tau_s, max_speed)
      yaw_rate = clip(wrap(psi' - psi) / tau_yaw_s, max_yaw_rate)

  In the map frame p, psi come from odometry; in the body frame (no odometry) p = 0, psi = 0 at
  each fresh setpoint and the pose since is dead-reckoned from the velocities sent.

Limits (`SafetyConfig`, defaults in brackets) and the intervention each one counts:

- ``speed_limit``: no velocity above ``max_speed`` (0.5 m/s), and no position setpoint farther
  than ``max_speed`` x 1 s from the last reported position;
- ``yaw_rate_limit``: no yaw rate above ``max_yaw_rate`` (45 deg/s);
- ``min_distance``: no position setpoint closer than ``min_distance`` (1.0 m, horizontal, drone
  centre to the estimated person) to the target (a controller set for less, e.g. ``d_desired``
  below it, is clamped here); at the setpoint rate a barrier keeps the approach speed towards
  the target at most (d - min_distance) / ``guard_tau_s``, which backs the drone off when the
  measured distance falls below min_distance. Backing off from a person beats the blind-speed
  cap below: the back-off may reach ``max_speed`` even backwards (a person walking at the drone
  faster than ``blind_speed`` would otherwise close in), but not an obstacle's barrier;
- ``geofence``: with odometry, no position setpoint farther than ``geofence`` (5 m) from the start;
- ``distance_jump``: a read-out that jumps more than ``distance_jump`` (1.5 m) between two frames
  of the same target (overlapping boxes, no mode switch) moves the yaw only;
- ``obstacle``: no motion towards an obstacle point (the depth map's, the target's box aside)
  nearer than ``obstacle_distance`` (0.8 m); farther ones limit the approach speed to
  (d - obstacle_distance) / ``guard_tau_s``. In the map frame the points of earlier frames that
  the current frame does not see (outside its field of view) are remembered for
  ``obstacle_memory_s`` (10 s; within 3 m), so a pillar the drone turns or slides away from still
  counts when it is beside the drone; the points a frame sees replace the memory within its view.
  In the body frame only the current frame's points count;
- ``blind_speed``: a motion whose bearing lies outside the camera's field of view (backwards,
  sideways beyond it) at most ``blind_speed`` (0.25 m/s);
- ``target_lost_land``: no target for ``lost_land_s`` (30 s; the controller searches meanwhile):
  land;
- ``frame_timeout_hold`` / ``link_lost_land``: no fresh frame for ``frame_timeout_s`` (1 s): hold;
  for ``link_land_s`` (5 s): land;
- ``odometry_lost_hold`` / ``odometry_lost_land``: in the map frame, no pose (the odometry lost,
  ``pose`` None in either call): hold at once, since nothing can be placed or flown to; for
  ``link_land_s``: land. The frames' commands meanwhile change nothing; the pose back, the drone
  flies the last setpoint again.

The position clamps run in the order min_distance, geofence, speed_limit. The velocity caps:
blind_speed, then speed_limit, then the barriers (obstacle, min_distance) all at once: the
velocity nearest the capped one that keeps every barrier (`closest_velocity`; one barrier after
another is not enough, the second can undo the first in a corner). Where nothing keeps both the
person's barrier and the obstacles' (a person pressing the drone against a wall), the obstacles
hold and the back-off goes as far as they allow. A barrier's velocity that points out of view is
held to blind_speed again, unless it backs off from the person; max_speed comes last. Counts: the
position clamps per frame where they acted, the velocity caps per setpoint where they acted, the
hold and the landings once per episode. Each reason is logged (``on_event``) when it starts
acting, not at every setpoint. A landing is final: the supervisor answers ``land`` from then on.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from depthnet.follow.controller import SEARCH, Command
from depthnet.follow.types import HOLD, VelocityCommand, iou, wrap_angle

REASONS = (
    "speed_limit",
    "yaw_rate_limit",
    "min_distance",
    "geofence",
    "distance_jump",
    "obstacle",
    "blind_speed",
    "target_lost_land",
    "frame_timeout_hold",
    "link_lost_land",
    "odometry_lost_hold",
    "odometry_lost_land",
)
FLY, HOLD_ACTION, LAND = "fly", "hold", "land"


@dataclass
class SafetyConfig:
    """The supervisor's limits (module docstring); every one a finite number > 0."""

    max_speed: float = 0.5  # m/s
    max_yaw_rate: float = 45.0  # deg/s
    min_distance: float = 1.0  # m, horizontal, drone centre to the estimated person
    geofence: float = 5.0  # m around the start pose (with odometry)
    distance_jump: float = 1.5  # m between two frames of the same target
    obstacle_distance: float = 0.8  # m
    blind_speed: float = 0.25  # m/s outside the camera's field of view
    lost_land_s: float = 30.0  # s without a target before landing
    frame_timeout_s: float = 1.0  # s without a frame before holding
    link_land_s: float = 5.0  # s without a frame before landing
    tau_s: float = 0.5  # s, the velocity law's position time constant
    tau_yaw_s: float = 0.3  # s, its yaw time constant
    guard_tau_s: float = 0.2  # s, the barriers' time constant (min_distance, obstacle)
    obstacle_band: float = 0.5  # m above and below the camera where a depth point is an obstacle
    obstacle_memory_s: float = 10.0  # s an obstacle point out of view is remembered (map frame)

    def __post_init__(self) -> None:
        from depthnet.follow.checks import check_safety_values

        for name, value in check_safety_values(asdict(self), lambda n: f"safety.{n}").items():
            setattr(self, name, value)


class Setpoint(NamedTuple):
    """A supervised setpoint: position ``p`` and yaw ``psi`` in ``frame`` ("map"; "body": relative
    to the pose at capture), the target estimate the barrier keeps away from, the obstacle points
    (N, 2) in the same frame, the camera's half field of view (rad), and ``action`` (fly / land;
    hold for a frame without a pose in the map frame)."""

    t: float
    frame: str
    p: tuple[float, float]
    psi: float
    action: str = FLY
    target: tuple[float, float] | None = None
    obstacles: np.ndarray | None = None
    half_fov: float | None = None
    reasons: tuple[str, ...] = ()


class Tick(NamedTuple):
    """One setpoint-rate output: ``action`` (fly / hold / land), the velocity (HOLD unless fly),
    and the reasons that acted on it."""

    action: str
    command: VelocityCommand
    reasons: tuple[str, ...] = ()


def _norm(v: Sequence[float]) -> float:
    return math.hypot(float(v[0]), float(v[1]))


def _toward(origin: Sequence[float], point: Sequence[float], radius: float, away_from=None):
    """The point at ``radius`` from ``origin`` in the direction of ``point`` (or of ``away_from``
    when ``point`` coincides with ``origin``)."""
    dx, dy = point[0] - origin[0], point[1] - origin[1]
    n = math.hypot(dx, dy)
    if n < 1e-9:
        if away_from is None:
            return (float(origin[0]) + radius, float(origin[1]))
        dx, dy = away_from[0] - origin[0], away_from[1] - origin[1]
        n = max(math.hypot(dx, dy), 1e-9)
    return (origin[0] + radius * dx / n, origin[1] + radius * dy / n)


def _outside(v: np.ndarray, psi: float, half_fov: float | None) -> bool:
    """Whether the motion ``v`` points outside the camera's view (no view known: it does)."""
    return half_fov is None or abs(wrap_angle(math.atan2(v[1], v[0]) - psi)) > half_fov


def closest_velocity(v: np.ndarray, normals: np.ndarray, allowed: np.ndarray) -> np.ndarray | None:
    """The velocity nearest ``v`` whose component along each unit normal ``normals[i]`` is at most
    ``allowed[i]`` (the barriers), or None when no velocity keeps them all.

    A quadratic programme in two unknowns, solved exactly by an active set: the most violated
    barrier joins the barriers that hold tight, the nearest velocity keeping those few is found
    among its candidates (`_nearest_keeping`), and the tight ones are kept; each round moves
    strictly farther from ``v``, so no set comes back and it ends, in a few rounds of one pass
    over the barriers each (a corner's hundreds of remembered points cost no more than a pass).
    Projecting onto the barriers one after another instead is not enough: the second projection
    can undo the first (two walls of a corner)."""
    v = np.asarray(v, dtype=np.float64)
    n, a = np.asarray(normals, dtype=np.float64).reshape(-1, 2), np.asarray(allowed, dtype=np.float64)
    x, tight = v, np.zeros(0, dtype=int)
    for _ in range(2 * len(a) + 8):
        over = n @ x - a
        worst = int(np.argmax(over)) if len(a) else 0
        if not len(a) or over[worst] <= _TOL:
            return x
        work = np.append(tight, worst)
        x = _nearest_keeping(v, n[work], a[work])
        if x is None:  # a few of the barriers already exclude each other
            return None
        tight = work[np.abs(n[work] @ x - a[work]) <= _TOL]
    return _nearest_keeping(v, n, a)  # not settled (a degenerate tie): every candidate


_TOL = 1e-7  # m/s: a barrier is kept (or tight) within this


def _nearest_keeping(v: np.ndarray, n: np.ndarray, a: np.ndarray) -> np.ndarray | None:
    """`closest_velocity` by its candidates: the answer keeps at most two barriers tight, so it is
    ``v`` itself, ``v`` projected onto one barrier's line or the crossing of two lines, whichever
    is nearest ``v`` among those that keep every barrier (None: none does). Quadratic in the
    number of barriers: for the few of an active set."""
    if not len(a) or np.all(n @ v <= a + _TOL):
        return v
    over = n @ v - a
    candidates = [v - np.maximum(over, 0.0)[:, None] * n]
    i, j = np.triu_indices(len(a), 1)
    det = n[i, 0] * n[j, 1] - n[i, 1] * n[j, 0]
    crossing = np.abs(det) > 1e-12
    i, j, det = i[crossing], j[crossing], det[crossing]
    candidates.append(
        np.stack([(a[i] * n[j, 1] - a[j] * n[i, 1]) / det, (n[i, 0] * a[j] - n[j, 0] * a[i]) / det], axis=1)
    )
    c = np.concatenate(candidates)
    order = np.argsort(np.hypot(c[:, 0] - v[0], c[:, 1] - v[1]), kind="stable")
    for start in range(0, len(order), 64):  # nearest first: the answer is usually among the first
        batch = c[order[start : start + 64]]
        ok = np.all(batch @ n.T <= a + _TOL, axis=1)
        if ok.any():
            return batch[int(np.argmax(ok))].copy()
    return None


@dataclass
class Supervisor:
    """Per-frame supervision and setpoint-rate velocities (module docstring). ``frame``: "map"
    (poses from odometry) or "body"; ``on_event(t, reason, text)``: an intervention started."""

    config: SafetyConfig = field(default_factory=SafetyConfig)
    frame: str = "map"
    on_event: Callable[[float, str, str], None] | None = None

    def __post_init__(self) -> None:
        if self.frame not in ("map", "body"):
            raise ValueError(f"frame must be 'map' or 'body', got {self.frame!r}")
        self.interventions: Counter[str] = Counter()
        self.events: list[tuple[float, str, str]] = []
        self.setpoint: Setpoint | None = None
        self.start: tuple[float, float] | None = None
        self.t0: float | None = None
        self.last_frame_t: float | None = None
        self.last_seen_t: float | None = None
        self.prev: tuple[float, tuple] | None = None  # (distance, box) of the last frame's target
        self.target: tuple[float, float] | None = None
        self.landing: str | None = None  # the reason of the landing, once decided
        self.holding = False
        self.pose_lost_t: float | None = None  # map frame: when the pose went missing
        self.pose_lost_noted = False  # its hold counted (once an episode)
        self.last_pose: tuple[float, float, float] | None = None  # map frame: the last one given
        self.active: set[str] = set()  # reasons acting at the last call (for onset logging)
        self.body_pose = [0.0, 0.0, 0.0]  # body frame: dead-reckoned since the last fresh setpoint
        self.last_tick: tuple[float, VelocityCommand] | None = None
        self.max_speed_sent = 0.0
        self.setpoints = 0
        self.memory = (np.zeros((0, 2)), np.zeros(0))  # remembered obstacle points (map) and when seen

    # ----------------------------------------------------------------- bookkeeping
    def _note(self, t: float, reasons: list[str], text: dict[str, str], level: str) -> tuple[str, ...]:
        for r in reasons:
            self.interventions[r] += 1
        now = {f"{level}:{r}" for r in reasons}
        for tag in sorted(now - {a for a in self.active if a.startswith(level + ":")}):
            r = tag.split(":", 1)[1]
            self.events.append((float(t), r, text.get(r, r)))
            if self.on_event is not None:
                self.on_event(float(t), r, text.get(r, r))
        self.active = {a for a in self.active if not a.startswith(level + ":")} | now
        return tuple(reasons)

    def counts(self) -> dict[str, int]:
        """``interventions``: reason -> count (only reasons that acted)."""
        return {r: self.interventions[r] for r in REASONS if self.interventions[r]}

    # ----------------------------------------------------------------- per frame
    def supervise(
        self,
        t: float,
        command: Command,
        pose: Sequence[float] | None = None,
        obstacles: np.ndarray | None = None,
        half_fov: float | None = None,
    ) -> Setpoint:
        """The supervised setpoint of one frame's command (module docstring); ``pose`` (x, y, yaw)
        in the map frame (ignored in the body frame), ``obstacles`` (N, 2) in the command's frame."""
        cfg, t = self.config, float(t)
        if self.t0 is None:
            self.t0 = self.last_seen_t = t
        self.last_frame_t = t
        self.holding = False
        if self.landing is not None:  # final: every frame from now on says land, and why
            if self.setpoint is None or self.setpoint.action != LAND:
                x, y, psi = self.last_pose or (0.0, 0.0, 0.0)
                sp = self.setpoint or Setpoint(t, self.frame, (x, y), psi)
                self.setpoint = sp._replace(action=LAND, reasons=(self.landing,))
            return self.setpoint
        body = self.frame == "body"
        if body:
            p_d, psi_d = (0.0, 0.0), 0.0
        elif pose is None:  # odometry lost: this frame's command cannot be placed
            if self.pose_lost_t is None:
                self.pose_lost_t = t
            return self._pose_lost_setpoint(t)
        else:
            self.pose_lost_t, self.pose_lost_noted = None, False
            p_d, psi_d = (float(pose[0]), float(pose[1])), float(pose[2])
            self.last_pose = (*p_d, psi_d)
            if self.start is None:
                self.start = p_d
        seen = command.target is not None and command.mode != SEARCH
        if seen:
            self.last_seen_t = t
        if command.mode == SEARCH:
            self.target, self.prev = None, None
        reasons: list[str] = []
        text: dict[str, str] = {}
        if t - self.last_seen_t >= cfg.lost_land_s:
            self.landing = "target_lost_land"
            text["target_lost_land"] = f"no target for {t - self.last_seen_t:.1f} s: landing"
            self._note(t, ["target_lost_land"], text, "frame")
            self.setpoint = Setpoint(t, self.frame, p_d, psi_d, LAND, reasons=("target_lost_land",))
            return self.setpoint
        if body and command.hold and self.setpoint is not None:
            return self.setpoint  # a held body-frame command refers to an earlier capture: keep flying it
        if body:  # a fresh capture: the new origin; a target estimate of an earlier one is void
            self.body_pose = [0.0, 0.0, 0.0]
            self.target = None
            if self.last_tick is not None:  # dead reckoning restarts here
                self.last_tick = (t, self.last_tick[1])
        p_c = (float(command.p_c[0]), float(command.p_c[1]))
        psi_c = float(command.psi_c)

        d = command.d_xy if seen else None
        if d is not None and math.isfinite(d):
            jump = self.prev is not None and not command.switched and iou(self.prev[1], command.box) > 0.0
            if jump and abs(d - self.prev[0]) > cfg.distance_jump:
                reasons.append("distance_jump")
                text["distance_jump"] = f"read-out jumped {self.prev[0]:.2f} -> {d:.2f} m: yaw only"
                p_c = p_d if body or self.setpoint is None else self.setpoint.p
            elif command.p_t is not None:
                self.target = (float(command.p_t[0]), float(command.p_t[1]))
            self.prev = (float(d), tuple(command.box))

        if self.target is not None and _norm((p_c[0] - self.target[0], p_c[1] - self.target[1])) < (
            cfg.min_distance - 1e-9
        ):
            reasons.append("min_distance")
            text["min_distance"] = f"setpoint nearer than {cfg.min_distance:g} m to the person: clamped"
            p_c = _toward(self.target, p_c, cfg.min_distance, away_from=p_d)
        if not body and _norm((p_c[0] - self.start[0], p_c[1] - self.start[1])) > cfg.geofence:
            reasons.append("geofence")
            text["geofence"] = f"setpoint beyond the {cfg.geofence:g} m geofence: clamped"
            p_c = _toward(self.start, p_c, cfg.geofence)
        if _norm((p_c[0] - p_d[0], p_c[1] - p_d[1])) > cfg.max_speed * 1.0:
            reasons.append("speed_limit")
            text["speed_limit"] = f"setpoint farther than {cfg.max_speed:g} m/s x 1 s: clamped"
            p_c = _toward(p_d, p_c, cfg.max_speed * 1.0)
        done = self._note(t, reasons, text, "frame")
        if not body and obstacles is not None:
            obstacles = self._remember(t, p_d, psi_d, np.asarray(obstacles, dtype=np.float64), half_fov)
        self.setpoints += 1
        self.setpoint = Setpoint(t, self.frame, p_c, psi_c, FLY, self.target, obstacles, half_fov, done)
        return self.setpoint

    def _pose_lost_setpoint(self, t: float) -> Setpoint:
        """What a frame without a pose (map frame) returns: a hold at the last known pose (the
        start of the map before any), the setpoint to fly once the pose is back left as it was."""
        x, y, psi = self.last_pose or (0.0, 0.0, 0.0)
        return Setpoint(t, self.frame, (x, y), psi, HOLD_ACTION, reasons=("odometry_lost_hold",))

    def _remember(self, t: float, p_d, psi_d: float, points: np.ndarray, fov: float | None) -> np.ndarray:
        """The map-frame obstacle points of this frame plus the remembered ones it does not see."""
        old, ages = self.memory
        if len(old):
            r = old - np.asarray(p_d)
            off = np.arctan2(r[:, 1], r[:, 0]) - psi_d
            bearing = np.abs(np.arctan2(np.sin(off), np.cos(off)))  # |off| wrapped to [0, pi]
            keep = (t - ages <= self.config.obstacle_memory_s) & (np.hypot(r[:, 0], r[:, 1]) <= 3.0)
            if fov is not None:
                keep &= bearing > fov
            old, ages = old[keep], ages[keep]
        points = points.reshape(-1, 2)
        self.memory = (np.concatenate([old, points]), np.concatenate([ages, np.full(len(points), t)]))
        return self.memory[0]

    # ----------------------------------------------------------------- setpoint rate
    def _dead_reckon(self, t: float) -> None:
        if self.last_tick is None:
            return
        t_prev, cmd = self.last_tick
        dt = max(0.0, t - t_prev)
        x, y, psi = self.body_pose
        if cmd.frame == "body":  # FLU velocity -> the capture frame
            vx = math.cos(psi) * cmd.vx - math.sin(psi) * cmd.vy
            vy = math.sin(psi) * cmd.vx + math.cos(psi) * cmd.vy
        else:
            vx, vy = cmd.vx, cmd.vy
        self.body_pose = [x + vx * dt, y + vy * dt, wrap_angle(psi + cmd.yaw_rate * dt)]

    def _odometry_lost(self, t: float) -> Tick:
        """Map frame, no pose: hold (counted once an episode); land after ``link_land_s``."""
        if self.pose_lost_t is None:
            self.pose_lost_t = t
        if not self.pose_lost_noted:
            self.pose_lost_noted = True
            return self._stop(t, HOLD_ACTION, "odometry_lost_hold", "no odometry (map-frame pose): holding")
        lost = t - self.pose_lost_t
        if lost >= self.config.link_land_s:
            self.landing = "odometry_lost_land"
            return self._stop(t, LAND, "odometry_lost_land", f"no odometry for {lost:.1f} s: landing")
        return self._stop(t, HOLD_ACTION, "", "")

    def _stop(self, t: float, action: str, reason: str, text: str) -> Tick:
        self._note(t, [reason] if reason else [], {reason: text}, "tick")
        self.last_tick = (t, HOLD)
        return Tick(action, HOLD, (reason,) if reason else ())

    def _barriers(self, p: np.ndarray, sp: Setpoint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The velocity barriers at position ``p``: unit normals towards each obstacle point within
        reach and towards the person, the approach speed each allows (module docstring), and their
        kind (0 obstacle, 1 the person). An obstacle farther than max_speed allows for cannot
        bind and is left out."""
        cfg = self.config
        normals, allowed, kinds = [np.zeros((0, 2))], [np.zeros(0)], [np.zeros(0, dtype=int)]
        if sp.obstacles is not None and len(sp.obstacles):
            r = np.asarray(sp.obstacles, dtype=np.float64).reshape(-1, 2) - p
            dist = np.hypot(r[:, 0], r[:, 1])
            a = np.maximum(0.0, (dist - cfg.obstacle_distance) / cfg.guard_tau_s)
            near = (dist > 1e-6) & (a < cfg.max_speed + 1e-9)
            normals.append(r[near] / dist[near, None])
            allowed.append(a[near])
            kinds.append(np.zeros(int(near.sum()), dtype=int))
        if sp.target is not None:
            r = np.asarray(sp.target, dtype=np.float64) - p
            d = float(np.hypot(*r))
            if d > 1e-6:
                normals.append((r / d)[None])
                allowed.append(np.array([(d - cfg.min_distance) / cfg.guard_tau_s]))
                kinds.append(np.ones(1, dtype=int))
        return np.concatenate(normals), np.concatenate(allowed), np.concatenate(kinds)

    def velocity(self, t: float, pose: Sequence[float] | None = None) -> Tick:
        """The velocity setpoint at time ``t`` from the pose now (map frame: (x, y, yaw), from
        odometry; ignored in the body frame): module docstring."""
        cfg, t = self.config, float(t)
        body = self.frame == "body"
        if body:
            self._dead_reckon(t)
        if self.landing is not None:
            return self._stop(t, LAND, "", "")
        if not body:
            if pose is None:
                return self._odometry_lost(t)
            self.pose_lost_t, self.pose_lost_noted = None, False
        sp = self.setpoint
        if sp is None or self.last_frame_t is None:
            return self._stop(t, HOLD_ACTION, "", "")
        stalled = t - self.last_frame_t
        if stalled >= cfg.link_land_s:
            self.landing = "link_lost_land"
            return self._stop(t, LAND, "link_lost_land", f"no frame for {stalled:.1f} s: landing")
        if stalled >= cfg.frame_timeout_s:
            reason = "" if self.holding else "frame_timeout_hold"
            self.holding = True
            return self._stop(t, HOLD_ACTION, reason, f"no frame for {stalled:.1f} s: holding")
        if body:
            x, y, psi = self.body_pose
        else:
            x, y, psi = (float(v) for v in pose[:3])
        reasons: list[str] = []
        v = np.array([(sp.p[0] - x) / cfg.tau_s, (sp.p[1] - y) / cfg.tau_s])
        p = np.array([x, y])

        blind = sp.half_fov
        if _norm(v) > cfg.blind_speed and _outside(v, psi, blind):
            v *= cfg.blind_speed / _norm(v)
            reasons.append("blind_speed")
        if _norm(v) > cfg.max_speed:
            v *= cfg.max_speed / _norm(v)
            reasons.append("speed_limit")
        normals, allowed, kinds = self._barriers(p, sp)
        if len(kinds):
            free = v
            v = closest_velocity(free, normals, allowed)
            backing_off = bool(np.any((kinds == 1) & (allowed < 0.0)))
            acted = np.abs(normals @ v - allowed) <= 1e-6 if v is not None else None
            if v is None:  # nothing keeps both the person and the obstacles: the obstacles first
                person = kinds == 1
                v = closest_velocity(
                    closest_velocity(free, normals[person], allowed[person]),
                    normals[~person],
                    allowed[~person],
                )
                acted = person | (np.abs(normals @ v - allowed) <= 1e-6)
            if not np.allclose(v, free, rtol=0.0, atol=1e-9):
                for kind, reason in ((0, "obstacle"), (1, "min_distance")):
                    if np.any(acted & (kinds == kind)):
                        reasons.append(reason)
                # the barrier's velocity may point where the camera cannot see: the blind-speed
                # cap again (scaling towards 0 keeps every obstacle barrier), unless it backs off
                if not backing_off and _norm(v) > cfg.blind_speed and _outside(v, psi, blind):
                    v *= cfg.blind_speed / _norm(v)
                    if "blind_speed" not in reasons:
                        reasons.append("blind_speed")
            if _norm(v) > cfg.max_speed:  # a back-off faster than max_speed
                v *= cfg.max_speed / _norm(v)
                if "speed_limit" not in reasons:
                    reasons.append("speed_limit")
        max_rate = math.radians(cfg.max_yaw_rate)
        rate = wrap_angle(sp.psi - psi) / cfg.tau_yaw_s
        if abs(rate) > max_rate:
            rate = math.copysign(max_rate, rate)
            reasons.append("yaw_rate_limit")
        if body:  # the capture frame -> the drone's body frame now (FLU)
            c, s = math.cos(psi), math.sin(psi)
            cmd = VelocityCommand(
                vx=c * v[0] + s * v[1], vy=-s * v[0] + c * v[1], yaw_rate=rate, frame="body"
            )
        else:
            cmd = VelocityCommand(vx=float(v[0]), vy=float(v[1]), yaw_rate=rate, frame="map")
        text = {
            "blind_speed": f"motion outside the field of view: at most {cfg.blind_speed:g} m/s",
            "obstacle": f"obstacle nearer than {cfg.obstacle_distance:g} m ahead: motion towards it removed",
            "speed_limit": f"velocity capped at {cfg.max_speed:g} m/s",
            "min_distance": f"approach towards the person limited at {cfg.min_distance:g} m",
            "yaw_rate_limit": f"yaw rate capped at {cfg.max_yaw_rate:g} deg/s",
        }
        done = self._note(t, reasons, text, "tick")
        self.last_tick = (t, cmd)
        self.max_speed_sent = max(self.max_speed_sent, cmd.speed)
        return Tick(FLY, cmd, done)


__all__ = ["FLY", "HOLD_ACTION", "LAND", "REASONS", "SafetyConfig", "Setpoint", "Supervisor", "Tick"]
