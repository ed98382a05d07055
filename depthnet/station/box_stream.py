"""Detections streamed while the runner runs: boxes lines on standard input or a UDP port.

``--boxes -`` and ``--boxes udp://HOST:PORT`` read the boxes-file lines
(`depthnet.station.boxes`) as they arrive, in a reader thread
(`depthnet.station.transport.LineReader`)::

    {"frame": 12, "boxes": [{"x1": 100, "y1": 40, "x2": 180, "y2": 300, "label": "person", "score": 0.91}]}
    {"timestamp": 0.433, "boxes": [...]}

A line is matched to a frame by its index (0-based, counted over every frame the source
captured, dropped ones included) or by the nearest timestamp (seconds on the source's clock:
frame index / fps for files and folders, seconds since the start for live sources) within the
tolerance. A line that arrives after its frame was published is counted late and never reaches
that frame. With ``wait_s`` > 0 the runner waits up to that long for a frame's line (it stops
waiting at once when a line for a later frame arrives or the stream ends), trading latency for
matches; a producer can send ``{"frame": k, "boxes": []}`` for a frame without detections.
Bad lines are counted and the first ones logged; they never stop the run. :class:`BoxStream`
answers ``lookup(frame, timestamp)`` like `BoxIndex`, so the runner does not care which it has.
"""

from __future__ import annotations

from typing import IO, Any

from depthnet.follow.types import Detection
from depthnet.station.boxes import DEFAULT_FPS, BoxesFileError, parse_line
from depthnet.station.transport import LineReader

__all__ = ["BoxStream", "is_stream", "parse_boxes_line"]


def is_stream(spec: str) -> bool:
    """Whether a ``--boxes`` value names a stream (``-`` or ``udp://...``) rather than a file."""
    return spec == "-" or spec.startswith("udp://")


def parse_boxes_line(obj: Any, where: str) -> tuple[int | None, float | None, list[Detection]]:
    """(frame, timestamp, detections) of one decoded boxes line; BoxesFileError when invalid."""
    if not isinstance(obj, dict):
        raise BoxesFileError(f'expected an object {{"frame"|"timestamp", ...}}, got {type(obj).__name__}')
    dets = parse_line(obj, where)  # the boxes file's two forms: a frame's 'boxes' list or one detection
    if "frame" in obj:
        frame = obj["frame"]
        if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0:
            raise BoxesFileError(f"'frame' must be a non-negative integer, got {frame!r}")
        return frame, None, dets
    if "timestamp" in obj:
        ts = obj["timestamp"]
        if isinstance(ts, bool) or not isinstance(ts, (int, float)):
            raise BoxesFileError(f"'timestamp' must be a number, got {ts!r}")
        return None, float(ts), dets
    raise BoxesFileError("needs a 'frame' (int) or 'timestamp' (seconds) key")


class BoxStream:
    """Boxes lines from ``source`` (``"-"``, ``"udp://HOST:PORT"`` or a text stream), looked up per frame."""

    def __init__(
        self, source: str | IO, *, tolerance: float = 0.5 / DEFAULT_FPS, wait_s: float = 0.0
    ) -> None:
        if wait_s < 0:
            raise ValueError(f"wait_s must be >= 0, got {wait_s}")
        self.reader = LineReader(source, parse_boxes_line, tolerance=tolerance)
        self.wait_s = float(wait_s)
        self.source = self.reader.name
        self.address = self.reader.address
        self.frames_matched = 0

    def lookup(self, frame: int, timestamp: float | None) -> list[Detection]:
        if self.wait_s > 0:
            self.reader.wait_for(frame, timestamp, self.wait_s)
        dets = self.reader.lookup(frame, timestamp)
        self.frames_matched += bool(dets)
        return dets

    def stats(self) -> dict[str, Any]:
        """Counts for the run summary: lines received, late, bad (with the first bad ones)."""
        r = self.reader
        return {
            "box_stream": self.source,
            "box_lines": r.lines,
            "box_lines_late": r.late,
            "box_lines_bad": r.bad,
            "box_frames_matched": self.frames_matched,
            "box_bad_examples": list(r.bad_examples),
        }

    def close(self) -> None:
        self.reader.close()
