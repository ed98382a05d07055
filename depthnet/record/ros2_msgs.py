"""The ROS 2 message definitions a flight record uses, in the concatenated form MCAP's ``ros2msg``
schema encoding takes (the main definition, then each dependency after a line of ``=`` and
``MSG: package/Type``), and the helpers that fill them.

Types (ROS 2 Humble): ``sensor_msgs/msg/Image`` (the depth, ``32FC1``), ``sensor_msgs/msg/
CompressedImage`` (the camera, JPEG), ``vision_msgs/msg/Detection2DArray`` (vision_msgs 4: the
box centre is a ``vision_msgs/Pose2D``; the track id in ``Detection2D.id``, the label and score in
the first hypothesis), ``geometry_msgs/msg/PoseStamped`` and ``std_msgs/msg/String`` (JSON).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

SEP = "=" * 80

_DEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/String": "string data",
    "sensor_msgs/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
        "uint32 step\nuint8[] data"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "vision_msgs/Point2D": "float64 x\nfloat64 y",
    "vision_msgs/Pose2D": "vision_msgs/Point2D position\nfloat64 theta",
    "vision_msgs/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y",
    "vision_msgs/ObjectHypothesis": "string class_id\nfloat64 score",
    "vision_msgs/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose"
    ),
    "vision_msgs/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id"
    ),
    "vision_msgs/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections",
}

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
DETECTIONS = "vision_msgs/msg/Detection2DArray"
POSE = "geometry_msgs/msg/PoseStamped"
STRING = "std_msgs/msg/String"


def _deps(name: str, seen: list[str]) -> None:
    for line in _DEFS[name].splitlines():
        t = line.split()[0].split("[")[0]
        if "/" in t and t not in seen:
            seen.append(t)
            _deps(t, seen)


def msgdef(datatype: str) -> str:
    """The concatenated definition of ``pkg/msg/Type`` (module docstring)."""
    name = datatype.replace("/msg/", "/")
    deps: list[str] = []
    _deps(name, deps)
    parts = [_DEFS[name]] + [f"{SEP}\nMSG: {d}\n{_DEFS[d]}" for d in deps]
    return "\n".join(parts) + "\n"


def header(t_ns: int, frame_id: str) -> dict[str, Any]:
    return {
        "stamp": {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)},
        "frame_id": frame_id,
    }


def pose_msg(t_ns: int, pose: Sequence[float], frame_id: str = "map") -> dict[str, Any]:
    """PoseStamped of (x, y, z, yaw) (ENU, yaw about z)."""
    x, y, z, yaw = (float(v) for v in pose)
    q = {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}
    return {
        "header": header(t_ns, frame_id),
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": q},
    }


def yaw_of(msg: Any) -> float:
    """The yaw of a decoded PoseStamped (rotation about z only)."""
    q = msg.pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def detection_msg(t_ns: int, detections: Sequence[Any], frame_id: str = "camera") -> dict[str, Any]:
    """Detection2DArray of `depthnet.follow.types.Detection` boxes (score NaN: none)."""
    out = []
    for d in detections:
        x1, y1, x2, y2 = (float(v) for v in d.box)
        score = math.nan if d.score is None else float(d.score)
        out.append(
            {
                "header": header(t_ns, frame_id),
                "results": [
                    {
                        "hypothesis": {"class_id": str(d.label), "score": score},
                        "pose": {
                            "pose": {
                                "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                            },
                            "covariance": [0.0] * 36,
                        },
                    }
                ],
                "bbox": {
                    "center": {"position": {"x": (x1 + x2) / 2.0, "y": (y1 + y2) / 2.0}, "theta": 0.0},
                    "size_x": x2 - x1,
                    "size_y": y2 - y1,
                },
                "id": "" if d.track_id is None else str(d.track_id),
            }
        )
    return {"header": header(t_ns, frame_id), "detections": out}


def detections_of(msg: Any) -> list[tuple[tuple[float, float, float, float], str, float | None, int | None]]:
    """(box, label, score, track id) of each detection of a decoded Detection2DArray."""
    out = []
    for d in msg.detections:
        c, w, h = d.bbox.center.position, d.bbox.size_x, d.bbox.size_y
        box = (c.x - w / 2.0, c.y - h / 2.0, c.x + w / 2.0, c.y + h / 2.0)
        hyp = d.results[0].hypothesis if d.results else None
        score = None if hyp is None or math.isnan(hyp.score) else float(hyp.score)
        out.append((box, hyp.class_id if hyp else "object", score, int(d.id) if d.id else None))
    return out


__all__ = ["COMPRESSED", "DETECTIONS", "IMAGE", "POSE", "STRING", "detection_msg", "detections_of", "msgdef"]
