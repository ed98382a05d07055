"""The operator's live view: a Foxglove WebSocket server (foxglove-sdk) fed once per step.

`LiveView(host, port)` binds the port at once (a port in use is a `ViewError` before the run) and
advertises these channels (Foxglove schemas: the SDK's own, what its panels draw natively):

| topic | schema | what |
|---|---|---|
| ``/camera/image`` | foxglove.CompressedImage | the camera frame, JPEG |
| ``/depth/image`` | foxglove.CompressedImage | the depth map colourised (near warm, far cold; black: no depth) |
| ``/camera/annotations`` | foxglove.ImageAnnotations | boxes, track ids, distances; the target thick and green |
| ``/scene`` | foxglove.SceneUpdate | the drone (a box with its heading arrow) and the people, map frame |
| ``/drone/pose`` | foxglove.PoseInFrame | the drone's pose (map frame ENU) |
| ``/control`` | JSON | mode, command (`Command.to_json`), target track id |
| ``/safety`` | JSON | the safety supervisor's report of the step ({} without one) |

``HOST:PORT`` (`parse_view`): ``127.0.0.1:8765`` for this machine only, ``0.0.0.0:8765`` for the
network. docs/flying.md says how to open it in Foxglove (and gives a layout).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

TOPICS = (
    "/camera/image",
    "/depth/image",
    "/camera/annotations",
    "/scene",
    "/drone/pose",
    "/control",
    "/safety",
)


class ViewError(ValueError):
    """A live view that cannot be served (the message names the address and the flag)."""


def parse_view(text: str, where: str = "--view") -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); the error names ``where``."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ViewError(f"{where}: expected HOST:PORT (e.g. 127.0.0.1:8765), got {text!r}")
    return host, int(port)


def _ts(t_ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(int(t_ns // 1_000_000_000), int(t_ns % 1_000_000_000))


def colourise(depth: np.ndarray, max_depth: float = 8.0) -> np.ndarray:
    """A BGR picture of a depth map in metres (JET, near red, far blue; invalid pixels black)."""
    import cv2

    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    scaled = np.where(valid, 255.0 * (1.0 - np.clip(d / max_depth, 0.0, 1.0)), 0.0).astype(np.uint8)
    out = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
    out[~valid] = 0
    return out


class LiveView:
    """The server and its channels; `publish` once per step, `close` at the end."""

    def __init__(self, host: str, port: int, *, where: str = "--view", name: str = "depthnet") -> None:
        import foxglove
        from foxglove.channels import (
            CompressedImageChannel,
            ImageAnnotationsChannel,
            PoseInFrameChannel,
            SceneUpdateChannel,
        )

        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.ctx)
        except RuntimeError as e:
            raise ViewError(f"{where}: cannot serve the live view on {host}:{port} ({e})") from None
        self.host, self.port = host, self.server.port
        ctx = self.ctx
        self.camera = CompressedImageChannel("/camera/image", context=ctx)
        self.depth = CompressedImageChannel("/depth/image", context=ctx)
        self.annotations = ImageAnnotationsChannel("/camera/annotations", context=ctx)
        self.scene = SceneUpdateChannel("/scene", context=ctx)
        self.pose = PoseInFrameChannel("/drone/pose", context=ctx)
        self.control = foxglove.Channel("/control", message_encoding="json", context=ctx)
        self.safety = foxglove.Channel("/safety", message_encoding="json", context=ctx)
        self.closed = False

    @property
    def address(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(
        self,
        t: float | None,
        *,
        image: np.ndarray | None = None,
        depth: np.ndarray | None = None,
        measurements: Sequence[Any] = (),
        target: int | None = None,
        command: dict[str, Any] | None = None,
        pose: Sequence[float] | None = None,
        people: Sequence[Sequence[float]] = (),
        safety: dict[str, Any] | None = None,
    ) -> None:
        """One step: ``measurements`` (`Measurement`s, their detections with track ids),
        ``target`` (index into them), ``pose`` (x, y, z, yaw), ``people`` [(x, y), ...]."""
        if self.closed:
            return
        import cv2
        from foxglove.messages import CompressedImage

        t_ns = int(round((time.time() if t is None else float(t)) * 1e9))
        ts = _ts(t_ns)
        if image is not None:
            ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(image), [cv2.IMWRITE_JPEG_QUALITY, 80])
            if ok:
                msg = CompressedImage(timestamp=ts, frame_id="camera", data=jpg.tobytes(), format="jpeg")
                self.camera.log(msg, log_time=t_ns)
        if depth is not None:
            ok, jpg = cv2.imencode(".jpg", colourise(depth))
            if ok:
                msg = CompressedImage(timestamp=ts, frame_id="camera", data=jpg.tobytes(), format="jpeg")
                self.depth.log(msg, log_time=t_ns)
        self.annotations.log(annotations(ts, measurements, target), log_time=t_ns)
        if pose is not None:
            self.scene.log(scene(ts, pose, people), log_time=t_ns)
            self.pose.log(pose_in_frame(ts, pose), log_time=t_ns)
        track_id = (command or {}).get("track_id")
        self.control.log({"t": t_ns / 1e9, "track_id": track_id, **(command or {})}, log_time=t_ns)
        self.safety.log(dict(safety or {}), log_time=t_ns)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.server.stop()


def _color(r: float, g: float, b: float, a: float = 1.0):
    from foxglove.messages import Color

    return Color(r=r, g=g, b=b, a=a)


def annotations(ts, measurements: Sequence[Any], target: int | None):
    """ImageAnnotations: each box a closed outline with ``id N  D m`` above it; the target green."""
    from foxglove.messages import (
        ImageAnnotations,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
        TextAnnotation,
    )

    points, texts = [], []
    for i, m in enumerate(measurements):
        det = m[0]
        x1, y1, x2, y2 = (float(v) for v in det.box)
        chosen = i == target
        col = _color(0.1, 0.9, 0.2) if chosen else _color(1.0, 0.7, 0.1)
        corners = [Point2(x=x1, y=y1), Point2(x=x2, y=y1), Point2(x=x2, y=y2), Point2(x=x1, y=y2)]
        points.append(
            PointsAnnotation(
                timestamp=ts,
                type=PointsAnnotationType.LineLoop,
                points=corners,
                outline_color=col,
                thickness=4.0 if chosen else 2.0,
            )
        )
        d = m[1]
        label = f"id {det.track_id}" if det.track_id is not None else det.label
        label += f"  {d:.2f} m" if d is not None and math.isfinite(d) else "  - m"
        if chosen:
            label = "TARGET " + label
        texts.append(
            TextAnnotation(
                timestamp=ts,
                position=Point2(x=x1, y=max(0.0, y1 - 4.0)),
                text=label,
                font_size=12.0,
                text_color=col,
                background_color=_color(0, 0, 0, 0.6),
            )
        )
    return ImageAnnotations(points=points, texts=texts)


def _quat(yaw: float):
    from foxglove.messages import Quaternion

    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def pose_in_frame(ts, pose: Sequence[float]):
    from foxglove.messages import Pose, PoseInFrame, Vector3

    x, y, z, yaw = (float(v) for v in pose)
    return PoseInFrame(
        timestamp=ts, frame_id="map", pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=_quat(yaw))
    )


def scene(ts, pose: Sequence[float], people: Sequence[Sequence[float]]):
    """SceneUpdate: the drone (a flat box and a heading arrow) and each person (a 1.7 m box)."""
    from foxglove.messages import (
        ArrowPrimitive,
        CubePrimitive,
        Pose,
        SceneEntity,
        SceneUpdate,
        Vector3,
    )

    x, y, z, yaw = (float(v) for v in pose)
    here = Pose(position=Vector3(x=x, y=y, z=z), orientation=_quat(yaw))
    drone = SceneEntity(
        timestamp=ts,
        frame_id="map",
        id="drone",
        cubes=[CubePrimitive(pose=here, size=Vector3(x=0.35, y=0.35, z=0.1), color=_color(0.2, 0.5, 1.0))],
        arrows=[
            ArrowPrimitive(
                pose=here,
                shaft_length=0.5,
                shaft_diameter=0.03,
                head_length=0.12,
                head_diameter=0.08,
                color=_color(0.2, 0.5, 1.0),
            )
        ],
    )
    entities = [drone]
    for k, p in enumerate(people):
        where = Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=0.85), orientation=_quat(0.0))
        col = _color(0.1, 0.9, 0.2) if k == 0 else _color(1.0, 0.7, 0.1)
        cube = CubePrimitive(pose=where, size=Vector3(x=0.3, y=0.5, z=1.7), color=col)
        entities.append(SceneEntity(timestamp=ts, frame_id="map", id=f"person{k}", cubes=[cube]))
    return SceneUpdate(entities=entities)


__all__ = ["TOPICS", "LiveView", "ViewError", "colourise", "parse_view"]
