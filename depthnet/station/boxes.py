"""The detector's boxes file (JSON lines, e.g. from a YOLO detector) and its look-up per frame.

Two line forms, mixed freely in one file::

    {"frame": 12, "boxes": [{"x1": 100, "y1": 40, "x2": 180, "y2": 300, "label": "person", "score": 0.91}]}
    {"frame": 12, "x1": 100, "y1": 40, "x2": 180, "y2": 300, "label": "person", "score": 0.91}
    {"timestamp": 0.433, "boxes": [...]}      # instead of "frame": matched to the nearest frame time

The first holds every detection of a frame, the second one detection (what many detectors
write); ``{"frame": 12}`` alone is a frame without detections. A line in neither form (e.g.
the detections under another key than ``boxes``) is refused naming file and line: no key the
reader does not know ever makes detections vanish. Keys it does not use inside a detection
(``class_id``, ``track_id`` ...) are ignored and listed by `BoxIndex.notes`. Corners given in
the other order (x1 > x2 or y1 > y2) are swapped and counted.
"""

from __future__ import annotations

import json
import math
from bisect import bisect_left
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthnet.errors import InputError
from depthnet.follow.types import Detection

#: nominal frame rate of the drone camera [Part 2 §1; MoNA Bench]
#: Defined here, where the boxes' timestamp tolerance needs it; `depthnet.station.sources` re-exports it.
DEFAULT_FPS = 30.0

CORNERS = ("x1", "y1", "x2", "y2")
DETECTION_KEYS = (*CORNERS, "label", "score")
LINE_KEYS = ("frame", "timestamp")
FORMS = (
    '{"frame"|"timestamp", "boxes": [{"x1", "y1", "x2", "y2", "label"?, "score"?}]} or one detection '
    '{"frame"|"timestamp", "x1", "y1", "x2", "y2", "label"?, "score"?}'
)


class BoxesFileError(InputError, ValueError):
    """A line of the boxes file is not valid (the message names file and line)."""


@dataclass
class BoxNotes:
    """What reading a boxes file changed or left out without refusing it."""

    ignored: dict[str, str] = field(default_factory=dict)  # unused key -> where it first appeared
    swapped: int = 0  # detections whose corners were given in the other order
    first_swapped: str = ""

    def ignore(self, keys, where: str) -> None:
        for key in sorted(keys):
            self.ignored.setdefault(key, where)

    def lines(self, source: str) -> list[str]:
        out = []
        if self.ignored:
            keys = ", ".join(f"{k!r} (first at {w})" for k, w in self.ignored.items())
            out.append(f"{source}: ignored keys the boxes reader does not use: {keys}")
        if self.swapped:
            out.append(
                f"{source}: {self.swapped} detection(s) with x1 > x2 or y1 > y2 (first at {self.first_swapped}): "
                "corners swapped"
            )
        return out


def _number(value, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise BoxesFileError(f"{where}: {what} must be a finite number, got {value!r}")
    return float(value)


def parse_detection(obj: Any, where: str, notes: BoxNotes | None = None) -> Detection:
    """One detection object ``{x1, y1, x2, y2, label?, score?}``; corners in the other order are swapped."""
    if not isinstance(obj, dict):
        raise BoxesFileError(f"{where}: a box must be an object with x1, y1, x2, y2, got {obj!r}")
    missing = [k for k in CORNERS if k not in obj]
    if missing:
        raise BoxesFileError(f"{where}: box is missing {', '.join(missing)}")
    x1, y1, x2, y2 = (_number(obj[k], k, where) for k in CORNERS)
    if x1 > x2 or y1 > y2:
        x1, x2, y1, y2 = min(x1, x2), max(x1, x2), min(y1, y2), max(y1, y2)
        if notes is not None:
            notes.first_swapped = notes.first_swapped or where
            notes.swapped += 1
    score = obj.get("score")
    score = None if score is None else _number(score, "score", where)
    if score is not None and not 0 <= score <= 1:
        raise BoxesFileError(
            f"{where}: score must be in [0, 1] (a detector's confidence), got {obj['score']!r}"
        )
    label = obj.get("label")
    if notes is not None:
        notes.ignore(set(obj) - set(DETECTION_KEYS), where)
    return Detection(box=(x1, y1, x2, y2), label="object" if label is None else str(label), score=score)


def parse_line(obj: dict[str, Any], where: str, notes: BoxNotes | None = None) -> list[Detection]:
    """The detections of one line (either form, see the module docstring); BoxesFileError otherwise."""
    corners = [k for k in CORNERS if k in obj]
    if "boxes" in obj:
        if corners:
            raise BoxesFileError(
                f"{where}: both a 'boxes' list and box corners ({', '.join(corners)}): a line is either a "
                "frame with its 'boxes' or one detection"
            )
        boxes = obj["boxes"]
        if not isinstance(boxes, list):
            raise BoxesFileError(f"{where}: 'boxes' must be a list, got {type(boxes).__name__}")
        extra = set(obj) - {*LINE_KEYS, "boxes"}
        holders = sorted(k for k in extra if isinstance(obj[k], (list, dict)))
        if holders:  # a second list/object beside 'boxes' may hold detections: never drop it silently
            raise BoxesFileError(
                f"{where}: unknown key(s) {holders} beside 'boxes'; detections belong in 'boxes' ({FORMS})"
            )
        if notes is not None:
            notes.ignore(extra, where)
        return [parse_detection(b, f"{where}: boxes[{i}]", notes) for i, b in enumerate(boxes)]
    if corners or "label" in obj or "score" in obj:  # one detection per line
        return [parse_detection({k: v for k, v in obj.items() if k not in LINE_KEYS}, where, notes)]
    extra = sorted(set(obj) - set(LINE_KEYS))
    if extra:  # detections under keys the reader does not know would vanish: refuse
        raise BoxesFileError(
            f"{where}: no 'boxes' list and no box corners, but key(s) {extra}: not a boxes line; expected {FORMS}"
        )
    return []  # {"frame": 3} alone: a frame without detections


class BoxIndex:
    """Detections per frame from a boxes JSONL file, looked up by frame index or timestamp.

    The whole file is read and validated when loaded, so a bad line stops the run before any
    frame is processed (BoxesFileError naming file and line). Lines with ``"frame"`` match that
    frame index (0-based, counted over every frame the source delivers); lines with only
    ``"timestamp"`` match the frame whose timestamp is nearest, within ``tolerance`` seconds.
    Blank lines are ignored; several lines for one frame are merged (so one detection per
    line reads like one line with every box of the frame). `notes` says what was ignored or
    normalised.
    """

    def __init__(self, tolerance: float = 0.5 / DEFAULT_FPS) -> None:
        self.by_frame: dict[int, list[Detection]] = {}
        self.times: list[float] = []
        self.by_time: list[list[Detection]] = []
        self.tolerance = float(tolerance)
        self.source = "<memory>"
        self.box_notes = BoxNotes()

    @classmethod
    def load(cls, path: str | Path, tolerance: float = 0.5 / DEFAULT_FPS) -> BoxIndex:
        path = Path(path)
        index = cls(tolerance)
        index.source = str(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise BoxesFileError(f"{path}: cannot read boxes file ({e.strerror})") from e
        except UnicodeDecodeError as e:
            raise BoxesFileError(f"{path}: not a text file ({e.reason} at byte {e.start})") from None
        timed: list[tuple[float, list[Detection]]] = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as e:
                raise BoxesFileError(f"{where}: not valid JSON ({e.msg} at column {e.colno})") from None
            if not isinstance(obj, dict):
                raise BoxesFileError(f"{where}: expected an object, {FORMS}; got {type(obj).__name__}")
            dets = parse_line(obj, where, index.box_notes)
            if "frame" in obj:
                frame = obj["frame"]
                if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0:
                    raise BoxesFileError(f"{where}: 'frame' must be a non-negative integer, got {frame!r}")
                index.by_frame.setdefault(frame, []).extend(dets)
            elif "timestamp" in obj:
                timed.append((_number(obj["timestamp"], "timestamp", where), dets))
            else:
                raise BoxesFileError(f"{where}: needs a 'frame' (int) or 'timestamp' (seconds) key")
        if not text.strip():
            raise BoxesFileError(
                f"{path}: empty boxes file (no lines); a frame without detections is a line "
                '{"frame": N, "boxes": []}'
            )
        timed.sort(key=lambda t: t[0])
        for t, dets in timed:
            if index.times and index.times[-1] == t:
                index.by_time[-1].extend(dets)
            else:
                index.times.append(t)
                index.by_time.append(list(dets))
        return index

    def notes(self) -> list[str]:
        """One line per thing the reader ignored (unused keys) or normalised (swapped corners)."""
        return self.box_notes.lines(self.source)

    def lookup(self, frame: int, timestamp: float | None) -> list[Detection]:
        if frame in self.by_frame:
            return self.by_frame[frame]
        if timestamp is None or not self.times:
            return []
        i = bisect_left(self.times, timestamp)
        best = min(
            (j for j in (i - 1, i) if 0 <= j < len(self.times)), key=lambda j: abs(self.times[j] - timestamp)
        )
        return self.by_time[best] if abs(self.times[best] - timestamp) <= self.tolerance else []

    def __len__(self) -> int:
        return len(self.by_frame) + len(self.times)
