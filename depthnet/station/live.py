"""The live loop's per-frame step around the depth: detector boxes in, controller commands out.

The pedestrian-following system of [Part 2 §2.5, §3.1] runs YOLO and the depth
network on the ground-control PC, reads the target's distance and bearing, and sends the P-type
controller's commands to the drone. `depthnet.station.runner.run` calls the functions of
this module once per frame, with ``tracking=None`` for a plain depth run:

- :func:`detect` - with a detector (``--detector``), its boxes replace the source's;
- :func:`track` - the frame's boxes through the tracker (``--tracker``, on by default), each
  box of a confirmed track with its ``track_id``; the drone's pose is sampled here, once a frame;
- :func:`line_fields` - the frame's extra output fields: ``queue_ms`` (capture -> start of
  processing), ``file`` (folder source), ``detect_ms`` (detector), ``control`` (the command);
- :func:`latency_ms` - capture -> publication, so a queue in front of the runner shows;
- :func:`finish` - frames dropped by a live source and the live counters into the summary; with
  a drone (``--drone``, `depthnet.station.flight.Flight`) the on-exit action first, then the
  flight's ``interventions``, ``landed``, ``setpoints_sent`` and ``max_speed_m_s``.

The ``observers`` (``--view``, ``--record``: `depthnet.station.observe`) get each frame's step
at the end of :func:`line_fields`: the image, the depth, the measurements with their track ids,
the command, the pose, the safety report and the camera.

The controller (`depthnet.follow.controller.TrackingController`) knows nothing of transports.
With ``--drone URL`` its command goes through the safety supervisor to the drone adapter
(`depthnet.station.flight`), with the pose of the adapter's telemetry when it reports one (map
frame); ``--commands udp://HOST:PORT`` is ``--drone udp://...`` (JSON datagrams, supervised as
every command is); without a drone (``--control``) it is only written into the line. Without the drone's odometry the controller
runs in the drone's body frame (p_d = 0, psi_d = 0 at each frame, setpoints relative to the pose
at capture; `depthnet.follow.controller`). Schemas: docs/tracking.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from statistics import median
from typing import Any

from depthnet.follow.controller import Command, TrackingController
from depthnet.follow.types import Detection, Measurement
from depthnet.station.sources import Frame

__all__ = [
    "Tracking",
    "candidates",
    "detect",
    "finish",
    "latency_ms",
    "line_fields",
    "rates",
    "setpoint_hz",
    "track",
]

REPORT_FIRST = 5  # detector errors logged one by one, then only counted


@dataclass
class Tracking:
    """What runs around the depth model in the live loop (each part optional).

    ``detector``: a callable BGR frame -> [Detection] (e.g. `depthnet.runtime.detector.YoloDetector`);
    ``controller``: the tracking controller; ``flight``: the supervisor and the drone adapter that
    every command leaves through (``--drone``, ``--commands``); ``track_labels``: the box labels
    the controller may follow (None: every box of the frame).
    """

    detector: Callable[[Any], list[Detection]] | None = None
    controller: TrackingController | None = None
    track_labels: frozenset[str] | None = None
    flight: Any = None  # `depthnet.station.flight.Flight` (``--drone``): supervisor and adapter
    tracker: Any = None  # `depthnet.follow.tracker.ByteTracker` (``--tracker on``)
    observers: list[Any] = field(default_factory=list)  # observe(step) once a frame (--view, --record)
    frame_pose: tuple[float, float, float, float] | None = None  # the telemetry's pose of this frame
    posed_frame: int | None = None  # the frame index `frame_pose` was sampled for
    last_yaw: float | None = None
    last_safety: dict[str, Any] | None = None
    target_ids: list[int] = field(default_factory=list)  # the track ids followed, in order
    identity_switches: int = 0  # the followed id changing within a TRACK phase
    followed_id: int | None = None
    detector_errors: int = 0
    detector_ms: list[float] = field(default_factory=list)
    mode_switches: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    last: Command | None = None
    created: float = field(default_factory=time.perf_counter)  # the flight streams from about here ...
    stream_end: float | None = None  # ... to here (`finish`, before the on-exit action)

    def __post_init__(self) -> None:
        map_pose = self.flight is not None and self.flight.frame == "map"
        if self.controller is not None and self.controller.config.frame != "body" and not map_pose:
            raise ValueError(
                "without a drone reporting its pose the controller must run in the body frame "
                "(ControllerConfig(frame='body', offset='bearing'))"
            )

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.detector is not None:
            ms = self.detector_ms
            out["detector_frames"] = len(ms)
            out["detector_ms_mean"] = round(sum(ms) / len(ms), 3) if ms else None
            out["detector_errors"] = self.detector_errors
        if self.controller is not None:
            out["control_frame"] = self.controller.config.frame
            out["control_steps"] = sum(self.modes.values())
            out["control_modes"] = dict(self.modes)
            out["mode_switches"] = self.mode_switches
            out["final_mode"] = self.controller.mode
        if self.flight is not None:
            out.update(self.flight.stats())
        if self.tracker is not None:
            out["tracks_confirmed"] = self.tracker.next_id - 1
            if self.controller is not None:
                out["target_track_ids"] = list(self.target_ids)
                out["identity_switches"] = self.identity_switches
        return out


def detect(tracking: Tracking | None, frame: Frame, say: Callable[[Frame, str], None]) -> None:
    """Run the detector on the frame and make its boxes the frame's detections (a detector
    error: no boxes for this frame, counted, the first ones logged)."""
    if tracking is None or tracking.detector is None:
        return
    t0 = time.perf_counter()
    try:
        frame.detections = list(tracking.detector(frame.image))
    except Exception as e:  # one failed detection never stops the runner
        frame.detections = []
        tracking.detector_errors += 1
        if tracking.detector_errors <= REPORT_FIRST:
            say(frame, f"detector failed ({type(e).__name__}: {e})")
    tracking.detector_ms.append(1000.0 * (time.perf_counter() - t0))


def _sample_pose(tracking: Tracking, frame: Frame) -> tuple[float, float, float, float] | None:
    """The drone's (x, y, z, yaw) for this frame, read from the telemetry once a frame, so the
    tracker, the controller and the record see the same pose."""
    if tracking.posed_frame != frame.index:
        tracking.posed_frame = frame.index
        tracking.frame_pose = tracking.flight.full_pose() if tracking.flight is not None else None
    return tracking.frame_pose


def _map_pose(tracking: Tracking, frame: Frame) -> tuple[float, float, float] | None:
    """(x, y, yaw) for the controller in the map frame, None in the body frame."""
    if tracking.flight is None or tracking.flight.frame != "map":
        return None
    p = _sample_pose(tracking, frame)
    return None if p is None else (p[0], p[1], p[3])


def track(tracking: Tracking | None, frame: Frame, detections: list[Detection], width: int, focal: float):
    """The frame's detections with the tracker's ids (unchanged without a tracker). With the
    drone's odometry (map frame) the tracker's predictions are turned by its yaw change since the
    last frame; the frame's image is the tracker's appearance cue."""
    if tracking is None or tracking.tracker is None:
        return detections
    pose = _map_pose(tracking, frame)
    yaw = None if pose is None else pose[2]
    change = None
    if yaw is not None and tracking.last_yaw is not None:
        change = math.remainder(yaw - tracking.last_yaw, 2 * math.pi)
    tracking.last_yaw = yaw
    return tracking.tracker.update(
        detections, camera_yaw_change=change, focal=focal, cx=width / 2.0, image=frame.image
    )


def candidates(
    meas: Sequence[Measurement], labels: frozenset[str] | None = None
) -> tuple[list[Measurement], list[int]]:
    """The frame's measurements the controller may follow, and each one's index in the frame's
    boxes: boxes outside the frame (no bearing) and labels outside ``labels`` are left out."""
    out: list[Measurement] = []
    index: list[int] = []
    for i, m in enumerate(meas):
        if m.bearing is None or (labels is not None and m.detection.label not in labels):
            continue
        out.append(m)
        index.append(i)
    return out, index


def _control(
    tracking: Tracking, frame: Frame, measurements: Sequence[Measurement], depth=None, camera=None
) -> dict[str, Any]:
    meas, index = candidates(measurements, tracking.track_labels)
    flight = tracking.flight
    pose = _map_pose(tracking, frame)
    cmd = tracking.controller.step(frame.timestamp, pose, meas)
    safety = None
    if flight is not None:  # the supervisor sees the candidates' index, before the line's renumbering
        focal = camera.focal if camera is not None else 1.0
        pitch = camera.pitch_down_deg if camera is not None else 0.0
        safety = flight.on_frame(cmd, pose, depth, focal, pitch)
    tracking.last_safety = safety
    if cmd.target is not None:
        cmd.target = index[cmd.target]  # from the candidates to the line's "boxes"
    tracking.modes[cmd.mode] = tracking.modes.get(cmd.mode, 0) + 1
    _count_identity(tracking, cmd)
    tracking.mode_switches += bool(cmd.switched)
    tracking.last = cmd
    doc = cmd.to_json()
    if flight is not None:
        flight.publish({**doc, "frame": frame.index})
    del doc["schema"]
    if safety is not None:
        doc["safety"] = safety
    return doc


def _count_identity(tracking: Tracking, cmd: Command) -> None:
    """The followed track ids and the switches between them within one TRACK phase."""
    if cmd.mode != "TRACK":
        tracking.followed_id = None
        return
    tid = cmd.track_id if cmd.target is not None else None
    if tid is None:
        return
    if tracking.followed_id is not None and tid != tracking.followed_id:
        tracking.identity_switches += 1
    tracking.followed_id = tid
    if tid not in tracking.target_ids:
        tracking.target_ids.append(tid)


def line_fields(
    tracking: Tracking | None,
    frame: Frame,
    measurements: Sequence[Measurement],
    t0: float,
    depth=None,
    camera=None,
) -> dict[str, Any]:
    """The frame's output fields besides the runner's own (``t0``: when the runner took the frame;
    ``depth``, ``camera``: the frame's depth map and camera, for the supervisor's obstacle check)."""
    fields: dict[str, Any] = {}
    if frame.capture_time is not None:
        fields["queue_ms"] = round(max(0.0, 1000.0 * (t0 - frame.capture_time)), 2)
    if frame.file is not None:
        fields["file"] = frame.file
    if tracking is not None and tracking.detector is not None and tracking.detector_ms:
        fields["detect_ms"] = round(tracking.detector_ms[-1], 2)
    if tracking is not None and tracking.controller is not None:
        fields["control"] = _control(tracking, frame, measurements, depth, camera)
    if tracking is not None and tracking.observers:
        _observe(tracking, frame, measurements, depth, camera)
    return fields


def _observe(tracking: Tracking, frame: Frame, measurements, depth, camera) -> None:
    """Hand the frame's step to each observer (the live view, the record)."""
    cmd = tracking.last if tracking.controller is not None else None
    now_wall, now = time.time(), time.perf_counter()
    captured = frame.capture_time if frame.capture_time is not None else now
    width = depth.shape[1] if depth is not None else frame.image.shape[1]
    step = {
        "t": frame.timestamp,
        "stamp": now_wall - (now - captured),  # the capture time on the wall clock, s
        "index": frame.index,
        "image": frame.image,
        "depth": depth,
        "measurements": list(measurements),
        "command": None if cmd is None else cmd.to_json(),
        "target": None if cmd is None else cmd.target,
        "pose": _sample_pose(tracking, frame),
        "safety": tracking.last_safety if tracking.flight is not None else None,
        "camera": {
            "focal": float(camera.focal) if camera is not None else None,
            "cx": width / 2.0,
            "pitch_down_deg": float(camera.pitch_down_deg) if camera is not None else 0.0,
        },
    }
    for o in tracking.observers:
        o.observe(step)


def latency_ms(frame: Frame, t0: float) -> float:
    """Milliseconds from the frame's capture (else from ``t0``, when the runner took it) to now."""
    start = frame.capture_time if frame.capture_time is not None else t0
    return 1000.0 * (time.perf_counter() - start)


def finish(tracking: Tracking | None, source: Any, boxes: Any, summary: Any, skips: Any) -> None:
    """Before the runner's summary is computed: the frames a live source dropped count as
    received and skipped ("stale"), and the live counters go into ``summary.live``."""
    live: dict[str, Any] = {}
    source_stats = getattr(source, "stats", None)
    if callable(source_stats):
        counts = source_stats()
        live.update({f"source_{k}": v for k, v in counts.items()})
        if counts.get("dropped"):
            summary.frames_received += counts["dropped"]
            skips["stale"] += counts["dropped"]
    box_stats = getattr(boxes, "stats", None)
    if callable(box_stats):
        live.update(box_stats())
    if tracking is not None and tracking.flight is not None:
        tracking.stream_end = time.perf_counter()
        tracking.flight.finish("end of run")  # the on-exit action, before its outcome is summarised
        stats = tracking.flight.stats()
        summary.interventions = stats["interventions"]
        summary.landed = stats["landed"]
        summary.setpoints_sent = stats["setpoints_sent"]
        summary.max_speed_m_s = stats["max_speed_m_s"]
        live["adapter"] = stats["adapter"]  # the adapter's own counters: setpoint rate, largest gap, timings
    if tracking is not None:
        live.update(tracking.stats())
    summary.live = live


def setpoint_hz(tracking: Tracking | None) -> float | None:
    """Setpoints the drone adapter sent a second, from the flight's start to the run's end (its
    own thread's rate, ``--setpoint-hz``, whatever the frame rate); None without a drone."""
    if tracking is None or tracking.flight is None or tracking.stream_end is None:
        return None
    streamed = tracking.stream_end - tracking.created
    sent = tracking.flight.stats()["setpoints_sent"]
    return round(sent / streamed, 3) if streamed > 0 else None


def rates(
    tracking: Tracking | None,
    *,
    depth_rate: str,
    loop_s: float,
    frames: int,
    depth_maps: int,
    worker: Any = None,
    ages_ms: Sequence[float] = (),
    without_depth: int = 0,
) -> dict[str, Any]:
    """The loop's rates over the ``loop_s`` seconds it ran: ``detector_hz`` (the detector's runs,
    else the ``frames`` read out), ``depth_hz`` (``depth_maps``), ``control_hz`` (controller
    steps), ``setpoint_hz`` (`setpoint_hz`); with the multi-rate loop's ``worker``
    (`depthnet.station.pipeline.NewestWorker`) its counters and the depth maps' ages."""

    def hz(n: int | None) -> float | None:
        return None if n is None or loop_s <= 0 else round(n / loop_s, 3)

    detector = tracking is not None and tracking.detector is not None
    controller = tracking is not None and tracking.controller is not None
    out: dict[str, Any] = {
        "depth_rate": depth_rate,
        "loop_s": round(loop_s, 3),
        "detector_hz": hz(len(tracking.detector_ms) if detector else frames),
        "depth_hz": hz(depth_maps),
        "control_hz": hz(sum(tracking.modes.values()) if controller else None),
        "setpoint_hz": setpoint_hz(tracking),
    }
    if worker is not None:
        out.update(
            depth_frames_offered=worker.offered,
            depth_frames_taken=worker.taken,
            depth_skipped=worker.replaced,
            lines_without_depth=without_depth,
            depth_age_ms_p50=round(float(median(ages_ms)), 2) if ages_ms else None,
            depth_age_ms_max=round(float(max(ages_ms)), 2) if ages_ms else None,
        )
    return out
