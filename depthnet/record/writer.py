"""The flight record: every step of a run into one MCAP file of ROS 2 messages (`FlightRecorder`).

Topics (log and publish times, and the header stamps, are the frame's capture time in ns):

| topic | type | what |
|---|---|---|
| ``/camera/image`` | sensor_msgs/CompressedImage | the camera frame, PNG (lossless: the tracker's appearance cue sees the same pixels in a replay; ``image_format="jpeg"`` for smaller files) |
| ``/depth/image`` | sensor_msgs/Image ``32FC1`` | the depth map the read-out used, metres, lossless |
| ``/detections`` | vision_msgs/Detection2DArray | the frame's boxes, ``id`` = track id ("" none) |
| ``/target`` | std_msgs/String (JSON) | the followed track, its box index, D_XY, bearing |
| ``/command`` | std_msgs/String (JSON) | the controller's command (`Command.to_json`) |
| ``/drone/pose`` | geometry_msgs/PoseStamped | the drone's pose at capture (map frame ENU) |
| ``/safety`` | std_msgs/String (JSON) | the safety supervisor's report of the step (a dict; {} without one) |

Metadata records: ``depthnet.run`` (what ran and with which settings, as JSON strings: what
`depthnet.record.replay` needs to re-run the step) and, written by `close`, ``depthnet.summary``
(the run's summary). The file is finished (summary section, index) by `close`; `open_record`
creates it before the run starts, so an unwritable path is an error before anything flies.
ROS 2 types (`depthnet.record.ros2_msgs`) rather than Foxglove's: the same file opens in
Foxglove and plays with ``ros2 bag play``, the papers' systems being ROS-based.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthnet.record import ros2_msgs as m
from depthnet.record.session import deferred_interrupts

TOPICS = {
    "/camera/image": m.COMPRESSED,
    "/depth/image": m.IMAGE,
    "/detections": m.DETECTIONS,
    "/target": m.STRING,
    "/command": m.STRING,
    "/drone/pose": m.POSE,
    "/safety": m.STRING,
}
RUN_META, SUMMARY_META = "depthnet.run", "depthnet.summary"


class RecordError(ValueError):
    """A record that cannot be written or read (the message names the file)."""


def _json(obj: Any) -> str:
    def clean(v: Any) -> Any:
        if isinstance(v, float):
            return v if math.isfinite(v) else None
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.generic):
            return clean(v.item())
        return v

    return json.dumps(clean(obj))


class FlightRecorder:
    """Writes one run; `step` per frame, `close` (with the summary) once. Use `open_record`."""

    def __init__(
        self, path: str | Path, run: dict[str, Any], *, image_format: str = "png", jpeg_quality: int = 85
    ) -> None:
        from mcap_ros2.writer import Writer  # the [view] extra

        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as e:
            raise RecordError(f"record {self.path}: cannot be written ({e.strerror or e})") from e
        self._writer = Writer(self._file)
        self._schemas = {t: self._writer.register_msgdef(dt, m.msgdef(dt)) for t, dt in TOPICS.items()}
        self._writer.add_metadata(RUN_META, {k: _json(v) for k, v in run.items()})
        if image_format not in ("png", "jpeg"):
            raise RecordError(f"record {self.path}: image_format must be png or jpeg, got {image_format!r}")
        self.format, self.quality = image_format, int(jpeg_quality)
        self.steps = 0
        self.closed = False

    def add_run(self, run: dict[str, Any]) -> None:
        """More run settings known only once the run started (the camera's intrinsics); a reader
        merges the ``depthnet.run`` records in order."""
        self._writer.add_metadata(RUN_META, {k: _json(v) for k, v in run.items()})

    def _put(self, topic: str, msg: dict[str, Any], t_ns: int) -> None:
        self._writer.write_message(
            topic, self._schemas[topic], msg, log_time=t_ns, publish_time=t_ns, sequence=self.steps
        )

    def step(
        self,
        t: float,
        *,
        image: np.ndarray | None,
        depth: np.ndarray | None,
        detections: Sequence[Any],
        command: dict[str, Any] | None,
        pose: Sequence[float] | None,
        target: dict[str, Any] | None = None,
        safety: dict[str, Any] | None = None,
        t_ns: int | None = None,
    ) -> None:
        """One frame captured at ``t`` seconds (sim time, or the wall clock's epoch seconds;
        ``t_ns``: the same in integer ns, exact). Ctrl-C / SIGTERM wait until the step is written
        (`deferred_interrupts`): the file is never left with half a message."""
        if self.closed:
            return
        t_ns = int(round(float(t) * 1e9)) if t_ns is None else int(t_ns)
        with deferred_interrupts():
            self._step(t_ns, image, depth, detections, command, pose, target, safety)

    def _step(self, t_ns, image, depth, detections, command, pose, target, safety) -> None:
        if image is not None:
            import cv2

            params = [cv2.IMWRITE_JPEG_QUALITY, self.quality] if self.format == "jpeg" else []
            ok, buf = cv2.imencode("." + self.format, np.ascontiguousarray(image), params)
            if ok:
                msg = {"header": m.header(t_ns, "camera"), "format": self.format, "data": buf.tobytes()}
                self._put("/camera/image", msg, t_ns)
        if depth is not None:
            d = np.ascontiguousarray(depth, dtype="<f4")
            h, w = d.shape[:2]
            msg = {
                "header": m.header(t_ns, "camera"),
                "height": h,
                "width": w,
                "encoding": "32FC1",
                "is_bigendian": 0,
                "step": 4 * w,
                "data": d.tobytes(),
            }
            self._put("/depth/image", msg, t_ns)
        self._put("/detections", m.detection_msg(t_ns, detections), t_ns)
        self._put("/target", {"data": _json(target or {})}, t_ns)
        self._put("/command", {"data": _json(command or {})}, t_ns)
        if pose is not None:
            self._put("/drone/pose", m.pose_msg(t_ns, pose), t_ns)
        self._put("/safety", {"data": _json(safety or {})}, t_ns)
        self.steps += 1

    def close(self, summary: dict[str, Any] | None = None) -> None:
        """Write the summary metadata and finish the file (index, summary section); idempotent."""
        if self.closed:
            return
        self.closed = True
        with deferred_interrupts():
            self._finish(summary)

    def _finish(self, summary: dict[str, Any] | None) -> None:
        try:
            self._writer.add_metadata(
                SUMMARY_META, {"summary": _json(summary or {}), "steps": str(self.steps)}
            )
            self._writer.finish()
        finally:
            self._file.close()


def open_record(
    path: str | Path | None, run: dict[str, Any], where: str = "--record"
) -> FlightRecorder | None:
    """A `FlightRecorder` for ``path`` (None: no record); the errors name ``where``."""
    if path is None or str(path) in ("", "None", "null"):
        return None
    if not str(path).endswith(".mcap"):
        raise RecordError(f"{where}: a record is an .mcap file, got {path!r}")
    try:
        return FlightRecorder(path, run)
    except RecordError as e:
        raise RecordError(f"{where}: {e}") from None


__all__ = ["RUN_META", "SUMMARY_META", "TOPICS", "FlightRecorder", "RecordError", "open_record"]
