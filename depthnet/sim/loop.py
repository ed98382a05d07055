"""The closed loop: render the drone's view, detect, estimate depth, read out, control, move.

One control step at simulated time t (`Simulation.step`):

1. render the room and the pedestrian from the drone's camera (`depthnet.synthetic.render_view`):
   RGB frame, true z-depth, the pedestrian's tight box of visible pixels and its pixel mask;
2. boxes: every person's true box of visible pixels labelled ``person`` (score 1; the pedestrian
   and the bystanders of ``people``, `depthnet.sim.people`), perturbed as a detector would by
   ``boxes`` (jitter, misses, false boxes), or a YOLO detector's boxes
   (`depthnet.runtime.detector.YoloDetector`) when one is given; then the detection events of the
   scenario: the boxes dropped at random with probability ``detection.drop_prob`` (one draw per
   step, seeded), and no box at all during ``detection.blackouts`` (the target lost: hidden);
   then the tracker's ids (``tracker``, `depthnet.follow.tracker`; null: none, the controller
   chooses by IoU with its last box as without a tracker);
3. depth: the true depth (``oracle``) or a network's (`ModelDepth`: a checkpoint or ONNX model
   from `depthnet.runtime.loader.open_model`, the correction D_c = c_o + c_s D applied as
   the ground station does);
4. read-out per box: the distance by ``readout`` (`depthnet.distance.box_distance`, default the
   paper's 17-point pattern), D_XY = D cos(pitch + mount offset) and the bearing
   psi_r = atan2(W/2 - x_obj, f_x), all by `depthnet.follow.measure.measure_boxes`, the ground
   station's own measurement;
5. the tracking controller (`depthnet.follow.controller.TrackingController`) -> psi_c, p_c;
6. the safety supervisor (`depthnet.follow.safety.Supervisor`, the ``safety`` settings): the
   command, the pose and the obstacles of the frame's depth (`depthnet.follow.obstacles`, the
   target's box aside) -> a supervised setpoint, or a landing;
7. the drone flies for one control period through the adapter interface
   (`depthnet.sim.adapter.SimDrone`, the dynamics of `depthnet.sim.drone.Drone`): at
   ``setpoint_hz`` the supervisor turns the setpoint into a velocity from the pose now
   (`Supervisor.velocity`), the adapter flies it.

Frame events (``detection``): ``stalls`` are intervals [t0, t1) during which no frame reaches
the ground-station logic (steps 2-6 do not run; the drone keeps flying the last setpoint until
the supervisor holds it, then lands it); the renderer still runs there, for the trace's truth.

Simulated time is decoupled from wall time: ``timing="fixed"`` advances it by
``control_period_s`` per step, the new command acting at once (reproducible given the seed);
``timing="measured"`` by the measured wall time of steps 2-5 (at least 1 ms), the drone flying
the previous command meanwhile: the loop runs as fast as the detector and the network allow,
each command acting one computation late (not reproducible).

The reference for every "true distance" (``true_distance_m``) is geometric: the read-out's
statistic (the mean over the 17 pattern points for ``17pt``) of the exact floor-plane distances
from the camera to the surface points that the pedestrian's own pixels of its true box show, so
background seen between the legs or beside the head never counts, and neither does the D cos(pitch)
approximation of the read-out (exact only for points at the camera's height). It is what a
perfect range sensor gives at the points the read-out samples, the role the paper's ZED camera
plays [Part 2 §3]. The floor-plane distance to the pedestrian's axis is traced too
(``axis_distance_m``): it exceeds the former by the depth of the body in front of its axis
(~0.1 m).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np

from depthnet.camera import PAPER_FOCAL
from depthnet.distance import BOX_METHODS, box_distance
from depthnet.follow.config import control_configs
from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.follow.correction import resolve_correction
from depthnet.follow.measure import measure_boxes
from depthnet.follow.obstacles import half_fov, obstacle_points, to_map
from depthnet.follow.safety import LAND, SafetyConfig, Supervisor
from depthnet.follow.tracker import TrackerConfig
from depthnet.follow.types import Detection
from depthnet.sim.adapter import SimDrone
from depthnet.sim.drone import Disturbance, DisturbanceConfig, Drone, DroneConfig
from depthnet.sim.people import BoxNoiseConfig, People
from depthnet.sim.world import PedestrianConfig, RoomConfig, World
from depthnet.synthetic import CameraPose, render_view

TIMINGS = ("fixed", "measured")


@dataclass
class DetectionConfig:
    """Detection and frame events: random drops, blackouts (intervals [t0, t1) s without any
    box) and stalls (intervals without any frame); the true box counts as a detection when at
    least ``min_box_px`` wide and high."""

    drop_prob: float = 0.0
    blackouts: list[tuple[float, float]] = field(default_factory=list)
    stalls: list[tuple[float, float]] = field(default_factory=list)
    min_box_px: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_prob <= 1.0:
            raise ValueError(f"detection.drop_prob must be in [0, 1], got {self.drop_prob}")
        self.blackouts = [(float(a), float(b)) for a, b in self.blackouts]
        self.stalls = [(float(a), float(b)) for a, b in self.stalls]

    def hidden(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.blackouts)

    def stalled(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.stalls)


class Seen(NamedTuple):
    """What one frame gave the ground-station logic (`Simulation.control`)."""

    detections: list[Detection]  # the detector's (or the true) boxes, before drops and tracking
    who: list[int]  # for each box of ``tracked``: the index of the person it belongs to (-1: none)
    tracked: list[Detection]  # the boxes the controller saw (after drops, with track ids)
    measured: list  # their measurements (depthnet.follow.types.Measurement)
    depth: np.ndarray | None  # the depth map
    target: int | None  # index into ``measured`` of the target


NOTHING_SEEN = Seen([], [], [], [], None, None)


@dataclass
class SimConfig:
    """A scenario and the loop's settings (the `sim` config group plus the top-level keys of
    configs/simulate.yaml)."""

    name: str = "paper"
    duration_s: float = 20.0
    control_period_s: float = 0.1
    physics_dt_s: float = 0.01
    timing: str = "fixed"
    image_size: tuple[int, int] = (240, 320)  # H, W of the rendered frames
    focal_px: float = PAPER_FOCAL  # at 640 px width, scaled with the width (the paper's camera)
    readout: str = "17pt"
    mount_offset_deg: float = 0.0
    seed: int = 0
    room: RoomConfig = field(default_factory=RoomConfig)
    pedestrian: PedestrianConfig = field(default_factory=PedestrianConfig)
    drone: DroneConfig = field(default_factory=DroneConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    setpoint_hz: float = 20.0  # the supervisor's velocity setpoints per simulated second
    people: list[dict[str, Any]] = field(default_factory=list)  # bystanders (depthnet.sim.people)
    boxes: BoxNoiseConfig = field(default_factory=BoxNoiseConfig)
    tracker: TrackerConfig | None = field(default_factory=TrackerConfig)

    _NESTED = {
        "room": RoomConfig,
        "pedestrian": PedestrianConfig,
        "drone": DroneConfig,
        "disturbance": DisturbanceConfig,
        "detection": DetectionConfig,
        "boxes": BoxNoiseConfig,
        "tracker": TrackerConfig,
    }

    def __post_init__(self) -> None:
        if self.timing not in TIMINGS:
            raise ValueError(f"timing must be one of {TIMINGS}, got {self.timing!r}")
        if self.readout not in BOX_METHODS:
            raise ValueError(f"readout must be one of {BOX_METHODS}, got {self.readout!r}")
        for key in ("duration_s", "control_period_s", "physics_dt_s", "focal_px", "setpoint_hz"):
            value = getattr(self, key)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value <= 0
            ):
                raise ValueError(f"sim.{key} must be a finite number > 0, got {value!r}")
        size = self.image_size
        if (
            not isinstance(size, (list, tuple))
            or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 32 for v in size)
        ):
            raise ValueError(f"sim.image_size must be [H, W], integers >= 32, got {size!r}")
        self.image_size = tuple(int(v) for v in self.image_size)
        for key, cls in self._NESTED.items():
            value = getattr(self, key)
            if not isinstance(value, cls) and not (key == "tracker" and value is None):
                setattr(self, key, _build(cls, value, key))
        # controller / safety: mappings of config keys, checked by the one validation (follow.config);
        # with a tracker the controller follows track ids, wanted for the tracker's track_buffer steps
        ctrl = None if isinstance(self.controller, ControllerConfig) else dict(self.controller or {})
        if ctrl is not None and self.tracker is not None:
            ctrl.setdefault("follow_ids", True)
            ctrl.setdefault("id_memory", self.tracker.track_buffer)
        safe = None if isinstance(self.safety, SafetyConfig) else self.safety
        if ctrl is not None or safe is not None:
            c, sf = control_configs(ctrl, safe)
            self.controller = c if ctrl is not None else self.controller
            self.safety = sf if safe is not None else self.safety

    @classmethod
    def from_dict(cls, d: dict[str, Any], **overrides: Any) -> SimConfig:
        """From plain nested dicts (e.g. ``OmegaConf.to_container(cfg.sim)``); unknown keys raise."""
        return _build(cls, {**d, **overrides}, "sim")


def _build(cls, value: Any, where: str):
    d = dict(value or {})
    known = {f.name for f in fields(cls) if not f.name.startswith("_")}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
    return cls(**d)


# ----------------------------------------------------------------------------- depth sources
class OracleDepth:
    """The true depth map: isolates the loop from the network's errors."""

    name = "oracle"

    def __call__(self, frame_bgr: np.ndarray, true_depth: np.ndarray) -> np.ndarray:
        return true_depth


class ModelDepth:
    """A deployed depth model (``predict(frame_bgr) -> metres``, the raw depth) and the correction
    of its read-out distances, resolved as the ground station does (the model's metadata or
    ``correction``; eq. 3 of the network's paper corrects distances, not maps)."""

    def __init__(self, model: Any, correction: Any = None) -> None:
        self.model = model
        self.correction, self.correction_desc = resolve_correction(model, correction)
        meta = model.meta
        self.name = f"{meta.model_name} {meta.precision} ({model.path.name})"

    def __call__(self, frame_bgr: np.ndarray, true_depth: np.ndarray) -> np.ndarray:
        return self.model.predict(frame_bgr)


def floor_range(depth: np.ndarray, meta: dict[str, Any]) -> np.ndarray:
    """Per pixel the floor-plane distance from the camera to the surface point it sees (m), from
    a z-depth map and the renderer's intrinsics and camera rotation."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float64) - meta["cx"]) / meta["fx"]
    v = (np.arange(h, dtype=np.float64) - meta["cy"]) / meta["fy"]
    R = np.asarray(meta["R_cam_to_world"], dtype=np.float64)
    # world offset = R @ (u z, v z, z); the renderer's horizontal axes are its X (row 0) and Z (row 2)
    ox = (R[0, 0] * u[None, :] + R[0, 1] * v[:, None] + R[0, 2]) * depth
    oz = (R[2, 0] * u[None, :] + R[2, 1] * v[:, None] + R[2, 2]) * depth
    return np.hypot(ox, oz)


def _r(v: float | None, digits: int = 4) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), digits)


# ----------------------------------------------------------------------------- the loop
class Simulation:
    """The closed loop of one scenario; `run` it, or call `step` repeatedly."""

    def __init__(
        self,
        cfg: SimConfig,
        depth: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        detector: Any = None,
    ) -> None:
        self.cfg = cfg
        world_ss, drop_ss, gust_ss, people_ss = np.random.SeedSequence(int(cfg.seed)).spawn(4)
        self.world = World(cfg.room, cfg.pedestrian, seed=world_ss, face=cfg.drone.start)
        self.drone = Drone(
            cfg.drone,
            cfg.room.size[:2],
            Disturbance(cfg.disturbance, np.random.default_rng(gust_ss)),
            cfg.physics_dt_s,
        )
        self.adapter = SimDrone(
            "sim",
            drone=self.drone,
            setpoint_hz=cfg.setpoint_hz,
            max_speed=cfg.safety.max_speed,
            max_yaw_rate=math.radians(cfg.safety.max_yaw_rate),
        )
        self.adapter.connect()
        self.controller = TrackingController(cfg.controller)
        self.supervisor = Supervisor(cfg.safety, frame=cfg.controller.frame)
        self.people = People(cfg.people, cfg.room, cfg.boxes, cfg.tracker, people_ss, face=cfg.drone.start)
        self.observers: list[Any] = []  # each gets observe(self, rec, step) (depthnet.record, depthnet.view)
        self.drop_rng = np.random.default_rng(drop_ss)
        self.depth = depth if depth is not None else OracleDepth()
        self.detector = detector
        self.t, self.k = 0.0, 0
        self.next_tick = 0.0
        self.cmd = None  # the controller's last command
        self.frame_action: str | None = None  # the supervised action of the last frame
        self.blocks = [(sorted(b["x"]), sorted(b["y"])) for b in cfg.room.furniture]

    def view(self) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """(BGR frame, true depth, render meta) of the drone's camera now."""
        cfg, (x, y, yaw) = self.cfg, self.drone.pose
        z = max(self.drone.z, 0.05)  # landed: the camera just above the floor
        pose = CameraPose(x, y, z, math.degrees(yaw), cfg.drone.pitch_down_deg)
        h, w = cfg.image_size
        people = [self.world.person(self.t), *self.people.persons(self.t)]
        rgb, depth, meta = render_view(
            self.world.scene, pose, h, w, people=people, focal=cfg.focal_px, with_instance=True
        )
        return np.ascontiguousarray(rgb[..., ::-1]), depth, meta

    def obstacle_distance(self) -> float | None:
        """The horizontal distance from the drone's centre to the nearest furniture block (m)."""
        x, y = self.drone.x, self.drone.y
        dists = [
            math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))
            for (x0, x1), (y0, y1) in self.blocks
        ]
        return min(dists) if dists else None

    def true_box(self, meta: dict[str, Any]) -> list[float] | None:
        box = meta["people"][0]["bbox"]
        m = self.cfg.detection.min_box_px
        if box is None or box[2] - box[0] < m or box[3] - box[1] < m:
            return None
        return [float(v) for v in box]

    def true_distance(self, depth: np.ndarray, meta: dict[str, Any], box) -> float | None:
        """The read-out's statistic of the floor-plane distances of the pedestrian's own pixels
        at its true box (see the module docstring)."""
        if box is None:
            return None
        body = np.where(meta["instance"] == -2, floor_range(depth, meta), np.nan)
        return box_distance(body, box, self.cfg.readout)

    def measure(self, depth: np.ndarray, dets: Sequence[Detection], fx: float) -> list:
        """The controller's measurements: the ground station's (`depthnet.follow.measure`)."""
        cfg = self.cfg
        return measure_boxes(
            depth,
            dets,
            focal=fx,
            readout=cfg.readout,
            pitch_down_deg=cfg.drone.pitch_down_deg,
            mount_offset_deg=cfg.mount_offset_deg,
            correction=getattr(self.depth, "correction", None),
        )

    def fly(self, t0: float, t1: float) -> np.ndarray:
        """Fly from ``t0`` to ``t1``: at each setpoint tick the supervisor's velocity from the pose
        then, the adapter flying it between ticks; returns the mean disturbance velocity."""
        period = 1.0 / self.cfg.setpoint_hz
        t, wind, total = t0, np.zeros(2), 0.0
        while t < t1 - 1e-12:
            if self.next_tick <= t + 1e-9:
                tick = self.supervisor.velocity(t, self.odometry(t))
                if tick.action == LAND:
                    if not self.drone.landing:
                        self.adapter.land()
                else:
                    self.adapter.send(tick.command)
                self.next_tick = t + period
            end = min(t1, self.next_tick)
            wind += self.adapter.advance(t, end - t) * (end - t)
            total += end - t
            t = end
        return wind / max(total, 1e-12)

    def odometry(self, t: float) -> tuple[float, float, float] | None:
        """The pose the ground-station logic gets at ``t``: the drone's, None in one of
        ``drone.odometry_gaps``."""
        return None if self.cfg.drone.odometry_lost(t) else self.drone.pose

    def control(self, t: float, frame: np.ndarray, true_depth: np.ndarray, meta: dict[str, Any], truth):
        """Steps 2-6 of one frame: (command, `Seen`, hidden, dropped, timings)."""
        cfg = self.cfg
        pose = self.odometry(t)
        t0 = time.perf_counter()
        dets, who, _ = self.people.boxes(meta, frame, self.detector, cfg.detection.min_box_px)
        hidden = cfg.detection.hidden(t)
        dropped = bool(self.drop_rng.random() < cfg.detection.drop_prob) and bool(dets) and not hidden
        seen, who = ([], []) if hidden or dropped else (dets, who)
        seen = self.people.track(seen, None if pose is None else pose[2], meta, frame)
        t1 = time.perf_counter()
        depth = self.depth(frame, true_depth)
        t2 = time.perf_counter()
        fx = float(meta["fx"])
        measured = self.measure(depth, seen, fx)
        index = [i for i, m in enumerate(measured) if m.bearing is not None]
        cmd = self.controller.step(t, pose, [measured[i] for i in index])
        points = obstacle_points(
            depth,
            fx,
            pitch_down_deg=cfg.drone.pitch_down_deg + cfg.mount_offset_deg,
            exclude=[cmd.box] if cmd.box is not None else [],
            band=cfg.safety.obstacle_band,
        )
        if self.supervisor.frame == "map":
            points = None if pose is None else to_map(points, pose)
        self.frame_action = self.supervisor.supervise(
            t, cmd, pose, points, half_fov(depth.shape[1], fx)
        ).action
        t3 = time.perf_counter()
        target = None if cmd.target is None else index[cmd.target]
        seen_step = Seen(dets, who, seen, measured, depth, target)
        return cmd, seen_step, hidden, dropped, (t0, t1, t2, t3)

    def step(self) -> dict[str, Any]:
        """One control step (module docstring); returns its trace record."""
        cfg, t = self.cfg, self.t
        x, y, yaw = self.drone.pose
        frame, true_depth, meta = self.view()
        person = meta["people"][0]
        truth = self.true_box(meta)
        stalled = cfg.detection.stalled(t)
        counts = dict(self.supervisor.interventions)
        if stalled:  # no frame reaches the ground-station logic
            seen, hidden, dropped, clock = NOTHING_SEEN, False, False, (0.0, 0.0, 0.0, 0.0)
            dt = cfg.control_period_s
            wind = self.fly(t, t + dt)
        elif cfg.timing == "fixed":  # the setpoint acts at once, for one control period
            self.cmd, seen, hidden, dropped, clock = self.control(t, frame, true_depth, meta, truth)
            dt = cfg.control_period_s
            wind = self.fly(t, t + dt)
        else:  # while the step computed, the drone flew the previous setpoint
            previous = self.supervisor.setpoint
            self.cmd, seen, hidden, dropped, clock = self.control(t, frame, true_depth, meta, truth)
            dt = max(clock[3] - clock[0], 1e-3)
            setpoint, self.supervisor.setpoint = self.supervisor.setpoint, previous
            wind = self.fly(t, t + dt)
            self.supervisor.setpoint = setpoint
        cmd = self.cmd
        t0, t1, t2, t3 = clock
        sp = self.supervisor.setpoint
        acted = {
            r: n - counts.get(r, 0) for r, n in self.supervisor.interventions.items() if n > counts.get(r, 0)
        }
        pt = cmd.p_t if cmd is not None and cmd.p_t else (None, None)
        fresh = cmd is not None and not stalled
        rec = {
            "step": self.k,
            "t": _r(t, 4),
            "dt": _r(dt, 5),
            "x": _r(x),
            "y": _r(y),
            "z": _r(self.drone.z),
            "yaw_deg": _r(math.degrees(yaw), 3),
            "ped_x": _r(person["x"]),
            "ped_y": _r(person["y"]),
            "ped_heading_deg": _r(person["heading_deg"], 2),
            "mode": cmd.mode if cmd is not None else "SEARCH",
            "switched": bool(fresh and cmd.switched),
            "detect_count": cmd.detect_count if cmd is not None else 0,
            "not_detect_count": cmd.not_detect_count if cmd is not None else 0,
            "detections": len(seen.detections),
            "track_id": cmd.track_id if cmd is not None else None,
            "target_person": None if seen.target is None else seen.who[seen.target],
            "people": [[_r(p["x"]), _r(p["y"])] for p in meta["people"][1:]],
            "hidden": hidden,
            "dropped": dropped,
            "stalled": stalled,
            "odometry_lost": cfg.drone.odometry_lost(t),
            "box": None if not fresh or cmd.box is None else [_r(v, 2) for v in cmd.box],
            "truth_box": truth,
            "estimate_m": _r(cmd.d_xy) if fresh else None,
            "true_distance_m": _r(self.true_distance(true_depth, meta, truth)),
            "axis_distance_m": _r(person["horizontal_distance"]),
            "obstacle_distance_m": _r(self.obstacle_distance()),
            "psi_r_deg": None if not fresh or cmd.psi_r is None else _r(math.degrees(cmd.psi_r), 3),
            "true_bearing_deg": _r(person["bearing_deg"], 3),
            "psi_c_deg": _r(math.degrees(cmd.psi_c), 3) if cmd is not None else None,
            "x_c": _r(cmd.p_c[0]) if cmd is not None else None,
            "y_c": _r(cmd.p_c[1]) if cmd is not None else None,
            "x_t": _r(pt[0]),
            "y_t": _r(pt[1]),
            "sp_x": _r(sp.p[0]) if sp is not None else None,
            "sp_y": _r(sp.p[1]) if sp is not None else None,
            "sp_psi_deg": _r(math.degrees(sp.psi), 3) if sp is not None else None,
            "action": self.frame_action,
            "interventions": acted,
            "landing": self.drone.landing,
            "landed": self.drone.landed,
            "speed_m_s": _r(self.drone.speed),
            "wind_x": _r(wind[0]),
            "wind_y": _r(wind[1]),
            "detect_ms": _r(1e3 * (t1 - t0), 3),
            "depth_ms": _r(1e3 * (t2 - t1), 3),
            "control_ms": _r(1e3 * (t3 - t2), 3),
            "latency_ms": _r(1e3 * (t3 - t0), 3),
        }
        if self.observers and not stalled:  # a stalled frame never reached the ground station
            step = {
                "frame": frame,
                "depth": seen.depth,
                "detections": seen.tracked,
                "measurements": seen.measured,
            }
            step.update(t=t, meta=meta, command=cmd, target=seen.target, pose=(x, y, self.drone.z, yaw))
            for o in self.observers:
                o.observe(self, rec, step)
        self.k += 1
        # fixed timing: t = k * period, free of the rounding a running sum accumulates
        self.t = self.k * cfg.control_period_s if cfg.timing == "fixed" else self.t + dt
        return rec

    def run(self, on_step: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
        """Steps until ``duration_s`` of simulated time; returns the trace."""
        trace = []
        while self.t < self.cfg.duration_s - 1e-9:
            rec = self.step()
            trace.append(rec)
            if on_step is not None:
                on_step(rec)
        return trace


__all__ = [
    "TIMINGS",
    "DetectionConfig",
    "ModelDepth",
    "OracleDepth",
    "SimConfig",
    "Simulation",
]
