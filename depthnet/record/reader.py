"""Reading a flight record back (`read_record`): the run's settings, its summary and its steps.

A step is every message of one capture time (`depthnet.record.writer`): the depth map as the
float32 array it was, the camera frame decoded, the detections with their recorded track ids,
the pose (x, y, z, yaw), the command, the target and the safety report (dicts).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthnet.record import ros2_msgs as m
from depthnet.record.writer import RUN_META, SUMMARY_META, RecordError


@dataclass
class RecordedStep:
    """The messages of one capture time ``t_ns``."""

    t_ns: int
    depth: np.ndarray | None = None
    image: np.ndarray | None = None
    detections: list[tuple] = field(default_factory=list)  # (box, label, score, track_id)
    pose: tuple[float, float, float, float] | None = None
    command: dict[str, Any] = field(default_factory=dict)
    target: dict[str, Any] = field(default_factory=dict)
    safety: dict[str, Any] = field(default_factory=dict)


@dataclass
class Record:
    path: Path
    run: dict[str, Any]
    summary: dict[str, Any] | None
    steps: list[RecordedStep]
    counts: dict[str, int]


def _decode_image(msg: Any) -> np.ndarray | None:
    import cv2

    return cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_COLOR)


def _depth(msg: Any) -> np.ndarray:
    if msg.encoding != "32FC1":
        raise RecordError(f"depth image encoding {msg.encoding!r}, expected 32FC1")
    dtype = ">f4" if msg.is_bigendian else "<f4"
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
    return rows[:, : 4 * msg.width].copy().view(dtype).reshape(msg.height, msg.width).astype(np.float32)


def read_record(path: str | Path, *, images: bool = True) -> Record:
    """The whole record at ``path`` (``images``: decode the camera frames too)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    if not path.is_file():
        raise RecordError(f"record {path}: no such file")
    steps: dict[int, RecordedStep] = {}
    counts: dict[str, int] = {}
    run: dict[str, Any] = {}
    summary = None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for meta in reader.iter_metadata():
                if meta.name == RUN_META:
                    run.update({k: json.loads(v) for k, v in meta.metadata.items()})
                elif meta.name == SUMMARY_META:
                    summary = json.loads(meta.metadata.get("summary", "{}"))
            for _, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
                topic = channel.topic
                counts[topic] = counts.get(topic, 0) + 1
                s = steps.setdefault(message.log_time, RecordedStep(message.log_time))
                if topic == "/depth/image":
                    s.depth = _depth(msg)
                elif topic == "/camera/image" and images:
                    s.image = _decode_image(msg)
                elif topic == "/detections":
                    s.detections = m.detections_of(msg)
                elif topic == "/drone/pose":
                    p = msg.pose.position
                    s.pose = (p.x, p.y, p.z, m.yaw_of(msg))
                elif topic in ("/command", "/target", "/safety"):
                    setattr(s, topic[1:], json.loads(msg.data))
    except RecordError:
        raise
    except Exception as e:  # a truncated or foreign file
        raise RecordError(f"record {path}: cannot be read ({type(e).__name__}: {e})") from e
    return Record(path, run, summary, [steps[k] for k in sorted(steps)], counts)


__all__ = ["Record", "RecordedStep", "read_record"]
