"""P-type tracking controller of the pedestrian-following drone (pure computation, no I/O).

Source: [Part 2 §2.5 "Tracking Control" and §3.1 "Experimental Setup"].

Geometry (map frame x/y, angles in radians, positive counter-clockwise seen from above, the
yaw convention of :mod:`depthnet.camera`): drone position p_d, yaw psi_d; bearing of the target
psi_r = atan2(W/2 - x_obj, l_f), positive when the target is left of the image centre
(:func:`bearing_rad`); horizontal distance D_XY from the depth read-out. The target then lies at

    p_t = p_d + D_XY [cos(psi_d + psi_r), sin(psi_d + psi_r)].

Control law (the paper's §2.5, gains K_psi = K_p = 1 by default)::

    psi_c = psi_d + K_psi psi_r
    p_c   = p_d + K_p p_e - o_desired,      p_e = p_t - p_d

Sign of p_e: the paper defines p_e = p_d - p_t but then writes p_d - p_t = D_XY [cos, sin],
which contradicts its own p_t (p_d - p_t = -D_XY [cos, sin]). With p_e = p_d - p_t the
command p_c = 2 p_d - p_t - o_desired moves *away* from the target and the loop diverges. This
module uses p_e = p_t - p_d, the right-hand side the paper prints, so with K_p = 1
p_c = p_t - o_desired: the drone settles at p_t - o_desired, at distance |o_desired| from the
pedestrian, with psi_r -> 0 (facing it). For K_p != 1 the fixed point of p_c = p_d is
K_p p_e = o_desired, i.e. a distance |o_desired| / K_p.

The offset o_desired (``ControllerConfig.offset``):

- ``"standoff"`` (default): o_desired = D_desired * unit(p_t - p_d), the line-of-sight direction
  [cos(psi_d + psi_r), sin(psi_d + psi_r)] frozen when the target is acquired (entry into TRACK);
  the drone stays on its side of the pedestrian, at D_desired, a unique equilibrium point in the
  map frame as the paper wants (a pure distance law would have a circle of equilibria).
- ``"paper"``: the printed o_desired = [D_desired, D_desired] in the map frame (§3.1); note that
  it settles at |o_desired| = sqrt(2) D_desired = 2.83 m for D_desired = 2 m, not at 2 m.
- ``"bearing"``: o_desired = D_desired * unit(p_t - p_d) recomputed at every step from the
  current line of sight: the drone closes the distance along the line of sight; the equilibrium
  is any point of the circle of radius D_desired, the one the drone reaches first.
- A 2-tuple (x, y): a fixed map-frame offset (the paper's §3.2 uses [0, D_desired]).

Modes and counters (§3.1). SEARCH (no target): command a ``search_yaw_deg`` (45 deg) yaw
rotation counter-clockwise, hold the position where SEARCH began, wait ``search_wait_s`` and
rotate again (the next rotation waits while the latest step saw a target). TRACK: the law above.
Each step with a target increments ``detect_count``, each step without one increments
``not_detect_count``; ``not_detect_count`` is reset to 0 whenever ``detect_count`` increases
(the paper's guard against YOLO's intermittent detections). SEARCH -> TRACK when
``detect_count >= detect_threshold`` (3), TRACK -> SEARCH when
``not_detect_count >= lost_threshold`` (10). Choices this module makes (the paper leaves them
open): both counters are reset to 0 on every mode switch, so a reacquisition needs
``detect_threshold`` fresh detections; in SEARCH, ``lost_threshold`` misses in a row also reset
``detect_count``, so isolated false positives spread over a long search do not add up to an
acquisition. In TRACK, a step without a target holds the last position and yaw commands.

Target choice among several detections, without a tracker (``follow_ids`` false): the one
overlapping the last chosen box best, when its IoU >= ``iou_keep`` (0.3); else the one the
``target`` policy picks (default: the highest score). The last box is kept through short misses
and forgotten when SEARCH begins.

With a tracker (``follow_ids`` true, `depthnet.follow.tracker`): only boxes with a ``track_id``
count. In SEARCH the ``target`` policy (`depthnet.follow.target`, default ``nearest``) picks
one, the id picked in the last step first while it is seen; the acquisition (SEARCH -> TRACK)
locks the id of its pick, and from then on the target is the box of that id and no other: a
frame without it is a miss, whatever else is seen, so a lost target ends in SEARCH, never in a
silent take-over of somebody else. The id stays wanted through SEARCH until it has been unseen
for more than ``id_memory`` steps (the tracker's ``track_buffer``: its track is gone then); a
reappearance before that re-acquires it (the same counters as any acquisition); after that the
policy picks anew (``id=N``: only N, for ever).

A detection without a valid depth (distance None or not finite) is a detection for the
counters and for the yaw (its bearing comes from the box alone, so the drone keeps facing the
pedestrian), but not for the position: p_c holds its last value (the drone's position when no
position command was made yet in this TRACK phase).

``hold`` marks a command that repeats the last setpoint (a SEARCH wait, a TRACK step without a
target): nothing new was measured. Every other command is a new setpoint. In the map frame a
step without a pose (the odometry lost) can place nothing: it returns a held command (x_c, y_c
null before any setpoint) and leaves the counters and the mode as they were; the safety
supervisor holds the drone meanwhile (``odometry_lost_hold``).

Body frame (``ControllerConfig.frame = "body"``), for a ground station without the drone's
odometry: every step uses p_d = (0, 0), psi_d = 0 whatever pose is passed, so each new setpoint
is relative to the drone's pose when the frame was captured: psi_c = K_psi psi_r is a yaw
change, p_c a displacement, a SEARCH rotation is ``search_yaw_deg`` from the current heading (not
added to the last one), and a depthless detection commands p_c = (0, 0) (stay). A held
command's values refer to the pose of the step that produced it: a receiver keeps executing its
last setpoint when ``hold`` is true, it must not apply the values again. Only the ``"bearing"``
offset is defined in the body frame (the others are directions fixed in the map frame).

JSON schema of one command datagram (:meth:`Command.to_json`, a flat object; angles in radians,
positions in metres in the map frame (body frame: relative to the drone at capture), null where
not defined)::

    {"schema": "depthnet.command/1", "t": float, "mode": "SEARCH"|"TRACK", "switched": bool,
     "hold": bool, "reference": "map"|"body",
     "psi_c": float, "x_c": float, "y_c": float,
     "target": int|null,            # index into the step's measurements
     "track_id": int|null,          # the followed track id (with a tracker), also while lost
     "box": [x1, y1, x2, y2]|null, "label": str|null, "score": float|null,
     "psi_r": float|null, "d_xy": float|null, "x_t": float|null, "y_t": float|null,
     "ox": float|null, "oy": float|null,            # o_desired used for p_c
     "detect_count": int, "not_detect_count": int}
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from depthnet.follow.target import parse_target
from depthnet.follow.types import Measurement, iou, wrap_angle

SEARCH, TRACK = "SEARCH", "TRACK"
OFFSET_MODES = ("standoff", "paper", "bearing")
FRAMES = ("map", "body")
COMMAND_SCHEMA = "depthnet.command/1"


@dataclass
class ControllerConfig:
    """Gains, setpoint, offset mode and mode-switch thresholds (defaults: the paper's §3.1)."""

    k_psi: float = 1.0
    k_p: float = 1.0
    d_desired: float = 2.0  # m
    offset: str | tuple[float, float] = "standoff"  # OFFSET_MODES or a fixed map-frame (x, y)
    detect_threshold: int = 3
    lost_threshold: int = 10
    search_yaw_deg: float = 45.0  # counter-clockwise rotation per search step
    search_wait_s: float = 2.0  # wait after a search rotation before the next one
    iou_keep: float = 0.3
    target: str | None = None  # target policy (depthnet.follow.target); None: score, nearest with ids
    follow_ids: bool = False  # follow one track id (boxes from a tracker)
    id_memory: int = 30  # steps a lost target's id stays wanted (the tracker's track_buffer)
    frame: str = "map"  # "map": poses from odometry; "body": no odometry, p_d = 0, psi_d = 0

    def __post_init__(self) -> None:
        from depthnet.follow.checks import check_controller_values

        names = ("k_psi", "k_p", "d_desired", "search_yaw_deg", "search_wait_s", "iou_keep")
        numbers = {n: getattr(self, n) for n in (*names, "detect_threshold", "lost_threshold")}
        for name, value in check_controller_values(numbers, lambda n: f"controller.{n}").items():
            setattr(self, name, value)
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.frame == "body" and self.offset != "bearing":
            raise ValueError(
                f"the body frame needs offset='bearing' (got {self.offset!r}: a direction fixed in the map "
                "frame, undefined without the drone's pose)"
            )
        if isinstance(self.offset, str):
            if self.offset not in OFFSET_MODES:
                raise ValueError(
                    f"offset must be one of {OFFSET_MODES} or an (x, y) pair, got {self.offset!r}"
                )
        else:
            vals = tuple(float(v) for v in self.offset)
            if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
                raise ValueError(f"a fixed offset must be two finite numbers, got {self.offset!r}")
            self.offset = vals
        if self.detect_threshold < 1 or self.lost_threshold < 1:
            raise ValueError("detect_threshold and lost_threshold must be at least 1")
        if self.search_wait_s < 0:
            raise ValueError(f"search_wait_s must be >= 0, got {self.search_wait_s}")
        if self.id_memory < 0:
            raise ValueError(f"id_memory must be >= 0, got {self.id_memory}")
        default = "nearest" if self.follow_ids else "score"
        self.target = str(parse_target(self.target or default, "controller.target"))

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> ControllerConfig:
        """Named settings: ``"default"`` (standoff offset, settles at d_desired) or ``"paper"``
        (the printed o_desired = [D_desired, D_desired], settles at sqrt(2) d_desired)."""
        presets = {"default": {}, "paper": {"offset": "paper"}}
        if name not in presets:
            raise ValueError(f"unknown controller preset {name!r}; known: {sorted(presets)}")
        return cls(**{**presets[name], **overrides})


@dataclass
class Command:
    """One control output: the mode, the yaw and position commands and what produced them."""

    t: float
    mode: str
    psi_c: float
    p_c: tuple[float, float]
    switched: bool = False
    hold: bool = False  # repeats the last setpoint: nothing new was measured
    reference: str = "map"  # the frame of the positions and yaw: "map" or "body" (relative to the drone)
    target: int | None = None  # index into the step's measurements
    track_id: int | None = None  # the followed track (with a tracker); wanted while lost
    box: tuple[float, float, float, float] | None = None
    label: str | None = None
    score: float | None = None
    psi_r: float | None = None
    d_xy: float | None = None
    p_t: tuple[float, float] | None = None  # estimated target position (map frame)
    offset: tuple[float, float] | None = None  # o_desired used for p_c
    detect_count: int = 0
    not_detect_count: int = 0

    def to_json(self) -> dict[str, Any]:
        """The flat JSON object of one command datagram (schema in the module docstring)."""

        def num(v: float | None) -> float | None:
            return None if v is None or not math.isfinite(v) else float(v)

        pt = self.p_t or (None, None)
        off = self.offset or (None, None)
        return {
            "schema": COMMAND_SCHEMA,
            "t": num(self.t),
            "mode": self.mode,
            "switched": bool(self.switched),
            "hold": bool(self.hold),
            "reference": self.reference,
            "psi_c": num(self.psi_c),
            "x_c": num(self.p_c[0]),
            "y_c": num(self.p_c[1]),
            "target": self.target,
            "track_id": self.track_id,
            "box": None if self.box is None else [num(v) for v in self.box],
            "label": self.label,
            "score": num(self.score),
            "psi_r": num(self.psi_r),
            "d_xy": num(self.d_xy),
            "x_t": num(pt[0]),
            "y_t": num(pt[1]),
            "ox": num(off[0]),
            "oy": num(off[1]),
            "detect_count": int(self.detect_count),
            "not_detect_count": int(self.not_detect_count),
        }


class TrackingController:
    """SEARCH/TRACK state machine around the P-type law; call :meth:`step` once per frame."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self.policy = parse_target(self.config.target, "controller.target")
        self.reset()

    def reset(self) -> None:
        """Back to the initial state: SEARCH, counters 0, no target, no pending rotation."""
        self.mode = SEARCH
        self.detect_count = 0
        self.not_detect_count = 0
        self.last_box: tuple[float, float, float, float] | None = None
        self.frozen_dir: tuple[float, float] | None = None  # standoff direction, set at acquisition
        self.hold_p: tuple[float, float] | None = None  # SEARCH: position held; TRACK: last p_c
        self.hold_psi: float | None = None  # last yaw command
        self.last_rotation_t: float | None = None
        self.target_id: int | None = None  # the followed (or wanted) track id, locked at acquisition
        self.candidate_id: int | None = None  # SEARCH without a wanted id: the last step's pick
        self.unseen = 0  # steps since the target id was last seen

    # ----------------------------------------------------------------- target choice
    def choose(self, measurements: Sequence[Measurement]) -> int | None:
        """Index of the target among ``measurements`` (None: none). Without ``follow_ids``: the
        kept one (best IoU with the last box, >= iou_keep), else the policy's pick (default the
        highest score). With ``follow_ids``: the box of the followed id, else (no id wanted) the
        policy's pick among the boxes with a track id."""
        if not measurements:
            return None
        if self.config.follow_ids:
            if self.target_id is not None:
                return next((i for i, m in enumerate(measurements) if m[0].track_id == self.target_id), None)
            tracked = [i for i, m in enumerate(measurements) if m[0].track_id is not None]
            if self.candidate_id is not None:
                same = [i for i in tracked if measurements[i][0].track_id == self.candidate_id]
                if same:
                    return same[0]
            pick = self.policy.pick([measurements[i] for i in tracked])
            return None if pick is None else tracked[pick]
        if self.last_box is not None:
            overlaps = [iou(self.last_box, m[0].box) for m in measurements]
            best = max(range(len(measurements)), key=lambda i: overlaps[i])
            if overlaps[best] >= self.config.iou_keep:
                return best
        return self.policy.pick(measurements)

    def _follow(self, measurements: Sequence[Measurement], idx: int | None) -> None:
        """The id bookkeeping of one step (``follow_ids``): remember the pick of a SEARCH without
        a wanted id, count the steps the wanted id is unseen, release it after ``id_memory``."""
        if not self.config.follow_ids:
            return
        if self.target_id is None:
            self.candidate_id = None if idx is None else measurements[idx][0].track_id
        elif idx is not None:
            self.unseen = 0
        else:
            self.unseen += 1
            if self.unseen > self.config.id_memory:
                self.target_id, self.unseen = None, 0

    # ----------------------------------------------------------------- offset
    def offset_for(self, los: tuple[float, float]) -> tuple[float, float]:
        """o_desired for the current line-of-sight unit vector ``los`` (map frame)."""
        cfg = self.config
        d = float(cfg.d_desired)
        if cfg.offset == "paper":
            return (d, d)
        if cfg.offset == "bearing":
            return (d * los[0], d * los[1])
        if cfg.offset == "standoff":
            u = self.frozen_dir if self.frozen_dir is not None else los
            return (d * u[0], d * u[1])
        return tuple(cfg.offset)  # a fixed (x, y)

    # ----------------------------------------------------------------- step
    def step(
        self, t: float, drone_pose: Sequence[float] | None, measurements: Sequence[Measurement]
    ) -> Command:
        """One control step at time ``t`` (s) for the pose (x, y, yaw) and this frame's
        measurements [(Detection, D_XY or None, psi_r in rad)]; returns the command. In the body
        frame the pose is ignored (None allowed): (0, 0, 0); in the map frame None (no odometry)
        gives a held command and changes nothing."""
        cfg = self.config
        body = cfg.frame == "body"
        if not body and drone_pose is None:
            return self._command(t, self.mode, False, hold=True)
        x_d, y_d, psi_d = (0.0, 0.0, 0.0) if body else (float(v) for v in drone_pose)
        p_d = (x_d, y_d)
        idx = self.choose(measurements)
        self._follow(measurements, idx)
        seen = idx is not None
        switched = False

        if seen:
            self.detect_count += 1
            self.not_detect_count = 0
        else:
            self.not_detect_count += 1

        if self.mode == SEARCH:
            if seen and self.detect_count >= cfg.detect_threshold:
                self._enter(TRACK, p_d, psi_d)
                switched = True
                if cfg.follow_ids:  # acquisition: the id is locked from here on
                    self.target_id, self.candidate_id, self.unseen = measurements[idx][0].track_id, None, 0
            elif not seen and self.not_detect_count >= cfg.lost_threshold:
                self.detect_count = self.not_detect_count = 0  # evidence expires
        elif not seen and self.not_detect_count >= cfg.lost_threshold:
            self._enter(SEARCH, p_d, psi_d)
            switched = True

        if self.mode == SEARCH:
            return self._search(t, p_d, psi_d, seen, switched)
        if seen:
            return self._track(t, p_d, psi_d, idx, measurements[idx], switched)
        return self._command(t, TRACK, switched, hold=True)

    def _enter(self, mode: str, p_d: tuple[float, float], psi_d: float) -> None:
        self.mode = mode
        self.detect_count = self.not_detect_count = 0
        self.frozen_dir = None
        self.last_rotation_t = None
        self.hold_p = p_d
        self.hold_psi = psi_d
        if mode == SEARCH:
            self.last_box = None

    def _command(self, t: float, mode: str, switched: bool, **fields: Any) -> Command:
        return Command(
            t=float(t),
            mode=mode,
            reference=self.config.frame,
            psi_c=math.nan if self.hold_psi is None else self.hold_psi,
            p_c=(math.nan, math.nan) if self.hold_p is None else self.hold_p,
            switched=switched,
            track_id=self.target_id,
            detect_count=self.detect_count,
            not_detect_count=self.not_detect_count,
            **fields,
        )

    def _search(self, t: float, p_d, psi_d: float, seen: bool, switched: bool) -> Command:
        if self.hold_p is None:  # first step ever
            self.hold_p, self.hold_psi = p_d, psi_d
        due = self.last_rotation_t is None or t - self.last_rotation_t >= self.config.search_wait_s
        rotate = due and not seen
        if rotate:
            # map frame: 45 deg more than the last rotation's setpoint; body frame: from the current heading
            base = self.hold_psi
            if self.config.frame == "body":
                base, self.hold_p = psi_d, p_d
            self.hold_psi = wrap_angle(base + math.radians(self.config.search_yaw_deg))
            self.last_rotation_t = float(t)
        return self._command(t, SEARCH, switched, hold=not (rotate or switched))

    def _track(self, t: float, p_d, psi_d: float, idx: int, m: Measurement, switched: bool) -> Command:
        cfg = self.config
        det, d_xy, psi_r = m[0], m[1], float(m[2])
        self.last_box = tuple(float(v) for v in det.box)
        heading = psi_d + psi_r
        los = (math.cos(heading), math.sin(heading))  # unit(p_t - p_d)
        if self.frozen_dir is None:
            self.frozen_dir = los  # acquisition: the standoff side is fixed from here on
        self.hold_psi = wrap_angle(psi_d + cfg.k_psi * psi_r)
        offset = self.offset_for(los)
        p_t = None
        valid = d_xy is not None and math.isfinite(d_xy)
        if valid:
            d_xy = float(d_xy)
            p_e = (d_xy * los[0], d_xy * los[1])  # p_t - p_d (see the module docstring)
            p_t = (p_d[0] + p_e[0], p_d[1] + p_e[1])
            self.hold_p = (p_d[0] + cfg.k_p * p_e[0] - offset[0], p_d[1] + cfg.k_p * p_e[1] - offset[1])
        elif cfg.frame == "body":
            self.hold_p = p_d  # stay: the last displacement refers to an earlier pose
        return self._command(
            t,
            TRACK,
            switched,
            target=idx,
            box=self.last_box,
            label=det.label,
            score=det.score,
            psi_r=psi_r,
            d_xy=d_xy if valid else None,
            p_t=p_t,
            offset=offset,
        )
