"""Live inputs of the ground station: the newest-frame reader of a live camera (a fake capture
faster than the model), --realtime playback of a folder, and detections streamed on UDP / stdin
while the runner runs."""

from __future__ import annotations

import json
import os
import socket
import time
from io import StringIO
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from depthnet.export.exporter import export_onnx
from depthnet.models import build_model
from depthnet.station.box_stream import BoxStream, parse_boxes_line
from depthnet.station.boxes import BoxesFileError
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import (
    CaptureSource,
    FolderSource,
    Frame,
    FrameSource,
    NewestFrameSource,
    open_source,
)
from depthnet.station.summary import Summary

H, W = 64, 96
TIMEOUT = 5.0


class SlowModel:
    """A depth model that takes ``delay`` seconds a frame (constant 3 m) and records when it ran."""

    def __init__(self, delay: float):
        self.delay = delay
        self.meta = SimpleNamespace(model_name="slow", precision="fp32", correction=None, max_depth=10.0)
        self.path = Path("slow.onnx")
        self.providers = ["fake"]
        self.starts: list[float] = []
        self.ends: list[float] = []

    def predict(self, image):
        self.starts.append(time.perf_counter())
        time.sleep(self.delay)
        self.ends.append(time.perf_counter())
        return np.full(image.shape[:2], 3.0, np.float32)


class FakeCamera:
    """A cv2.VideoCapture stand-in delivering a frame every ``period`` seconds, for ever."""

    def __init__(self, period: float, count: int = 0):
        self.period, self.count = period, count
        self.times: list[float] = []  # perf_counter when each frame was delivered
        self.released = False

    def isOpened(self):  # noqa: N802 - the cv2 name
        return True

    def get(self, prop):
        return {cv2.CAP_PROP_FPS: 1.0 / self.period, cv2.CAP_PROP_FRAME_COUNT: self.count}.get(prop, 0.0)

    def read(self):
        time.sleep(self.period)
        self.times.append(time.perf_counter())
        return True, np.full((H, W, 3), len(self.times) % 256, np.uint8)

    def release(self):
        self.released = True


def lines_of(out: StringIO) -> list[dict]:
    return [json.loads(line) for line in out.getvalue().splitlines() if line.strip()]


def test_live_camera_keeps_the_newest_frame_and_counts_the_dropped():
    camera, model = FakeCamera(period=0.002), SlowModel(delay=0.04)
    capture = CaptureSource("fake-camera", capture=camera)
    assert capture.live
    source = NewestFrameSource(capture)
    out = StringIO()
    # the depth network on every frame the loop takes (--depth-rate every; newest: tests/test_multirate.py)
    summary = run(
        model, source, options=RunnerOptions(max_frames=12, log_every=0, depth_rate="every"), out=out
    )
    lines = lines_of(out)
    frames = [line["frame"] for line in lines]
    assert len(lines) == 12 and summary.end_reason == "max frames (12)"
    assert frames == sorted(set(frames)) and frames[-1] > 3 * len(frames)  # gaps: frames were dropped

    stats = source.stats()
    assert stats["delivered"] == 12 and stats["dropped"] > 100
    assert stats["captured"] == stats["delivered"] + stats["dropped"]
    assert summary.frames_received == stats["captured"] and summary.skip_reasons["stale"] == stats["dropped"]
    assert summary.frames_skipped == stats["dropped"]
    assert summary.data_utilisation == pytest.approx(12 / stats["captured"])
    assert summary.live["source_dropped"] == stats["dropped"] and camera.released

    for j, (line, k) in enumerate(zip(lines, frames)):
        # the newest frame: hardly any frame newer than k existed when the model started on k
        newer = sum(t < model.starts[j] for t in camera.times[k + 1 :])
        assert newer <= 2, (k, newer)
        # latency runs from the capture: it holds the queueing and the model's time
        assert 0.0 <= line["queue_ms"] < 40.0
        assert line["latency_ms"] >= line["queue_ms"] + 1000 * model.delay - 0.5
        assert line["latency_ms"] >= 1000 * (model.ends[j] - camera.times[k]) - 1.0


def test_folder_in_order_or_in_real_time(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(8):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((H, W, 3), 10 * i, np.uint8))

    out = StringIO()  # in order: every file, named in the output, no drops
    summary = run(SlowModel(0.02), open_source(str(folder)), options=RunnerOptions(log_every=0), out=out)
    lines = lines_of(out)
    assert [line["file"] for line in lines] == [f"{i:03d}.png" for i in range(8)]
    assert summary.frames_processed == 8 and "stale" not in summary.skip_reasons and summary.live == {}

    source = open_source(str(folder), fps=50.0, realtime=True)  # 8 frames in 0.16 s, 0.05 s a frame
    assert isinstance(source, NewestFrameSource) and source.pace
    out, t0 = StringIO(), time.perf_counter()
    summary = run(SlowModel(0.05), source, options=RunnerOptions(log_every=0, depth_rate="every"), out=out)
    wall = time.perf_counter() - t0
    lines = lines_of(out)
    frames = [line["frame"] for line in lines]
    assert wall >= 7 / 50.0  # played at 50 fps, not as fast as the disk reads
    assert 2 <= len(lines) < 8 and frames == sorted(set(frames)) and frames[-1] == 7  # the last one is kept
    assert [line["file"] for line in lines] == [f"{k:03d}.png" for k in frames]
    assert [line["timestamp"] for line in lines] == pytest.approx([k / 50.0 for k in frames])
    assert summary.end_reason == "end of folder"
    stats = source.stats()
    assert stats["captured"] == 8 and stats["dropped"] == 8 - len(lines)
    assert summary.frames_received == 8 and summary.skip_reasons["stale"] == stats["dropped"]


def test_live_or_recorded_capture():
    assert CaptureSource("0", capture=FakeCamera(0.01)).live  # a camera index
    assert CaptureSource("rtsp://cam/stream", capture=FakeCamera(0.01, count=-1)).live
    assert not CaptureSource("http://host/clip.avi", capture=FakeCamera(0.01, count=6)).live  # recorded media
    assert isinstance(FolderSource, type)


def test_failing_driver_ends_the_live_source():
    class Broken(FrameSource):
        name = "broken"

        def __iter__(self):
            yield Frame(0, 0.0, np.zeros((H, W, 3), np.uint8))
            raise RuntimeError("driver gone")

    source = NewestFrameSource(Broken())
    got = list(source)
    assert len(got) <= 1 and source.end_reason == "source failed (RuntimeError: driver gone)"
    source.close()


def box_line(frame=None, timestamp=None, x1=10.0):
    obj = {"boxes": [{"x1": x1, "y1": 5.0, "x2": x1 + 20.0, "y2": 50.0, "label": "person", "score": 0.9}]}
    if frame is not None:
        obj["frame"] = frame
    if timestamp is not None:
        obj["timestamp"] = timestamp
    return (json.dumps(obj) + "\n").encode()


def test_udp_boxes_matched_while_the_runner_runs():
    """A producer sends each frame's line just before the camera hands the frame over (as a
    detector on the drone would); frame 3 has no line but frame 4's arrives first, frame 5's
    comes after frame 5 was published (late), frame 7's is matched by its timestamp."""
    stream = BoxStream("udp://127.0.0.1:0", tolerance=0.5 / 30, wait_s=0.5)
    port = stream.address[1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(payload: bytes, lines_expected: int):
        tx.sendto(payload, ("127.0.0.1", port))
        assert stream.reader.wait_lines(lines_expected, TIMEOUT)

    class Camera(FrameSource):
        name, fps = "camera with a detector", 30.0

        def __iter__(self):
            n = 0
            for i in range(8):
                if i == 3:
                    n += 1
                    send(box_line(frame=4, x1=14.0), n)  # nothing for 3; the producer is at 4
                elif i == 6:
                    n += 1
                    send(box_line(frame=5, x1=15.0), n)  # frame 5 was published: a late line
                    n += 1
                    send(b"{not json", n)
                if i in (0, 1, 2, 6):
                    n += 1
                    send(box_line(frame=i, x1=10.0 + i), n)
                elif i == 7:
                    n += 1
                    send(box_line(timestamp=7 / 30 + 0.01, x1=17.0), n)
                yield Frame(i, i / 30, np.zeros((H, W, 3), np.uint8))

    out = StringIO()
    try:
        summary = run(SlowModel(0.001), Camera(), boxes=stream, options=RunnerOptions(log_every=0), out=out)
    finally:
        stream.close()
        tx.close()
    lines = lines_of(out)
    x1 = {line["frame"]: [b["box"][0] for b in line["boxes"]] for line in lines}
    assert x1 == {0: [10.0], 1: [11.0], 2: [12.0], 3: [], 4: [14.0], 5: [], 6: [16.0], 7: [17.0]}
    live = summary.live
    assert (live["box_lines"], live["box_lines_late"], live["box_lines_bad"]) == (7, 1, 1)
    assert live["box_frames_matched"] == 6 and "not valid JSON" in live["box_bad_examples"][0]
    assert "box_lines_late 1" in summary.text()


def test_box_line_parser():
    assert parse_boxes_line({"frame": 2, "boxes": []}, "x") == (2, None, [])
    frame, ts, dets = parse_boxes_line(json.loads(box_line(timestamp=0.5)), "x")
    assert (frame, ts, dets[0].box) == (None, 0.5, (10.0, 5.0, 30.0, 50.0))
    for bad, message in [
        ([1], "expected an object"),
        ({"frame": -1}, "non-negative"),
        ({"frame": 1, "boxes": {}}, "must be a list"),
        ({"boxes": []}, "needs a 'frame'"),
        ({"frame": 1, "boxes": [{"x1": 1}]}, "missing"),
    ]:
        with pytest.raises(BoxesFileError, match=message):
            parse_boxes_line(bad, "x")


@pytest.fixture(scope="module")
def onnx_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("live") / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


def test_boxes_on_stdin_through_the_cli(onnx_model, tmp_path, monkeypatch):
    from depthnet.station.cli import main

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((H, W, 3), 40 * i, np.uint8))
    r, w = os.pipe()
    stdin, pipe = os.fdopen(r, "r"), os.fdopen(w, "w")
    monkeypatch.setattr("sys.stdin", stdin)
    import threading

    def produce():  # a detector process writing to our standard input, one line at a time
        for i in range(4):
            time.sleep(0.05)
            line = box_line(frame=i, x1=5.0 * i) if i != 2 else box_line(timestamp=2 / 30, x1=60.0)
            pipe.write(line.decode())
            pipe.flush()
        pipe.close()

    producer = threading.Thread(target=produce, daemon=True)
    producer.start()
    out, summary_path = tmp_path / "out.jsonl", tmp_path / "s.json"
    argv = ["--model", str(onnx_model), "--source", str(folder), "--boxes", "-", "--box-wait", "2"]
    rc = main(argv + ["--out", str(out), "--summary", str(summary_path), "--log-every", "0"])
    producer.join(TIMEOUT)
    stdin.close()
    assert rc == 0
    lines = [json.loads(t) for t in out.read_text().splitlines()]
    assert [[b["box"][0] for b in line["boxes"]] for line in lines] == [[0.0], [5.0], [60.0], [15.0]]
    assert all(b["distance"] is not None for line in lines for b in line["boxes"])
    assert [line["file"] for line in lines] == [f"{i:03d}.png" for i in range(4)]
    live = json.loads(summary_path.read_text())["live"]
    assert (live["box_stream"], live["box_lines"], live["box_lines_late"]) == ("<stdin>", 4, 0)


def test_summary_live_field_defaults_empty():
    assert Summary(source="x").to_dict()["live"] == {}
