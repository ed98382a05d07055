"""The boxes file: the one-detection-per-line form is read, a line in neither documented form is
refused naming file and line (unknown keys never make detections vanish), keys a detection
carries beyond x1..y2/label/score are listed, swapped corners are normalised."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from depthnet.distance import box_distance
from depthnet.station.boxes import BoxesFileError, BoxIndex
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import Frame, FrameSource


def write(path: Path, lines: list) -> Path:
    path.write_text("\n".join(line if isinstance(line, str) else json.dumps(line) for line in lines) + "\n")
    return path


def test_one_detection_per_line_is_read(tmp_path):
    path = write(
        tmp_path / "dets.jsonl",
        [
            {"frame": 3, "x1": 10, "y1": 20, "x2": 30, "y2": 40, "label": "person", "score": 0.9},
            {"frame": 3, "x1": 50, "y1": 5, "x2": 60, "y2": 25},
            {"frame": 4, "boxes": [{"x1": 1, "y1": 2, "x2": 3, "y2": 4}]},  # the frame form, in the same file
            {"frame": 4, "x1": 5, "y1": 6, "x2": 7, "y2": 8, "label": "chair"},
            {"timestamp": 0.2, "x1": 0, "y1": 0, "x2": 9, "y2": 9, "score": 0.5},
            {"frame": 5},  # a frame without detections
        ],
    )
    index = BoxIndex.load(path)
    three = index.lookup(3, None)
    assert [(d.box, d.label, d.score) for d in three] == [
        ((10.0, 20.0, 30.0, 40.0), "person", 0.9),
        ((50.0, 5.0, 60.0, 25.0), "object", None),
    ]
    assert [d.label for d in index.lookup(4, None)] == ["object", "chair"]
    assert index.lookup(5, None) == [] and index.lookup(6, 0.2)[0].score == 0.5
    assert index.notes() == []


@pytest.mark.parametrize(
    "line, message",
    [
        ({"frame": 3, "detections": [{"x1": 1, "y1": 2, "x2": 3, "y2": 4}]}, r"key\(s\) \['detections'\]"),
        ({"frame": 3, "bbox": [1, 2, 3, 4], "label": "person"}, "box is missing x1, y1, x2, y2"),
        ({"frame": 3, "bbox": [1, 2, 3, 4]}, r"key\(s\) \['bbox'\]"),
        ({"frame": 3, "left": 1, "top": 2, "right": 3, "bottom": 4}, "no 'boxes' list and no box corners"),
        (
            {"frame": 1, "boxes": [], "dets": [{"x1": 1, "y1": 2, "x2": 3, "y2": 4}]},
            r"\['dets'\] beside 'boxes'",
        ),
        (
            {"frame": 1, "boxes": [], "x1": 1, "y1": 2, "x2": 3, "y2": 4},
            "both a 'boxes' list and box corners",
        ),
        ({"frame": 1, "x1": 1, "y1": 2, "x2": 3}, "missing y2"),
        ([1, 2, 3, 4], "expected an object"),
    ],
)
def test_lines_in_no_documented_form_are_refused_naming_file_and_line(tmp_path, line, message):
    path = write(tmp_path / "boxes.jsonl", [{"frame": 0, "boxes": []}, line])
    with pytest.raises(BoxesFileError, match=message) as err:
        BoxIndex.load(path)
    assert f"{path}:2" in str(err.value)


def test_unused_keys_are_listed_not_silently_dropped(tmp_path):
    path = write(
        tmp_path / "boxes.jsonl",
        [
            {"frame": 0, "image": "a.jpg", "boxes": [{"x1": 1, "y1": 2, "x2": 3, "y2": 4, "class_id": 0}]},
            {"frame": 1, "x1": 1, "y1": 2, "x2": 3, "y2": 4, "track_id": 7},
        ],
    )
    index = BoxIndex.load(path)
    assert len(index.lookup(0, None)) == 1 and len(index.lookup(1, None)) == 1
    (note,) = index.notes()
    for key, line in (("class_id", 1), ("image", 1), ("track_id", 2)):
        assert f"'{key}' (first at {path}:{line}" in note


class KnownDepth:
    def __init__(self, depth: np.ndarray) -> None:
        self.depth = depth
        self.meta = SimpleNamespace(correction=None, model_name="known", precision="fp32", max_depth=10.0)
        self.path, self.providers = Path("known.onnx"), ["stub"]

    def predict(self, frame):
        return self.depth.copy()


class Stub(FrameSource):
    name = "stub"

    def __iter__(self):
        yield Frame(0, 0.0, np.zeros((64, 96, 3), np.uint8))


class Lines:
    def __init__(self):
        self.lines = []

    def write(self, text):
        self.lines += [json.loads(t) for t in text.splitlines() if t.strip()]

    def flush(self):
        pass


def test_swapped_corners_are_normalised_and_counted(tmp_path):
    path = write(
        tmp_path / "boxes.jsonl",
        [
            {
                "frame": 0,
                "boxes": [{"x1": 40, "y1": 50, "x2": 10, "y2": 20}, {"x1": 10, "y1": 20, "x2": 40, "y2": 50}],
            },
            {"frame": 0, "x1": 10, "y1": 50, "x2": 40, "y2": 20},
        ],
    )
    index = BoxIndex.load(path)
    assert [d.box for d in index.lookup(0, None)] == [(10.0, 20.0, 40.0, 50.0)] * 3
    (note,) = index.notes()
    assert "2 detection(s) with x1 > x2 or y1 > y2" in note and f"{path}:1: boxes[0]" in note
    rows, cols = np.mgrid[0:64, 0:96]
    depth = (1.0 + 0.01 * rows + 0.02 * cols).astype(np.float32)
    sink = Lines()
    run(KnownDepth(depth), Stub(), boxes=index, out=sink, options=RunnerOptions(log_every=0))
    expected = box_distance(depth, (10, 20, 40, 50))
    assert [b["distance"] for b in sink.lines[0]["boxes"]] == [pytest.approx(expected, abs=1e-4)] * 3
