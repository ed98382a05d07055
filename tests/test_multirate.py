"""The multi-rate loop (``--depth-rate newest``): boxes and controller on every frame, the depth
network in its own thread on the newest frame it can take; ``every`` keeps the sequential lines;
a bad ``--depth-rate`` is a usage error."""

from __future__ import annotations

import json
import math
import threading
import time
from io import StringIO
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from depthnet.drone.base import open_drone
from depthnet.errors import ModelInputError
from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.follow.safety import SafetyConfig
from depthnet.follow.types import Detection
from depthnet.station.cli import main
from depthnet.station.flight import Flight
from depthnet.station.live import Tracking
from depthnet.station.pipeline import NewestWorker
from depthnet.station.runner import RunnerOptions, depth_rate, run
from depthnet.station.sources import FolderSource, Frame, FrameSource, NewestFrameSource

H, W = 64, 96
BOX = (30.0, 10.0, 60.0, 60.0)


class SlowModel:
    """A depth model taking ``delay`` seconds a frame; its depth is constant, 0.5 + value / 32 m
    where ``value`` is the frame's first pixel, so a read-out tells which frame's map it read."""

    def __init__(self, delay: float):
        self.delay = delay
        self.meta = SimpleNamespace(model_name="slow", precision="fp32", correction=None, max_depth=10.0)
        self.path = Path("slow.onnx")
        self.providers = ["fake"]
        self.calls = 0

    def predict(self, image):
        time.sleep(self.delay)
        self.calls += 1
        return np.full(image.shape[:2], 0.5 + float(image[0, 0, 0]) / 32.0, np.float32)


class Frames(FrameSource):
    """``n`` frames at ``fps``, frame i filled with i % 64, one person box moving right a pixel a frame."""

    name = "frames"

    def __init__(self, n: int, fps: float = 20.0):
        self.n, self.fps = n, fps

    def __iter__(self):
        for i in range(self.n):
            image = np.full((H, W, 3), i % 64, np.uint8)
            box = (BOX[0] + i % 20, BOX[1], BOX[2] + i % 20, BOX[3])
            yield Frame(i, i / self.fps, image, detections=[Detection(box, "person", 0.9)])
        self.end_reason = "end of frames"


def lines_of(out: StringIO) -> list[dict]:
    return [json.loads(t) for t in out.getvalue().splitlines() if t.strip()]


def body_tracking(**kw) -> Tracking:
    return Tracking(controller=TrackingController(ControllerConfig(frame="body", offset="bearing")), **kw)


def test_newest_runs_control_at_the_frame_rate_while_the_depth_runs_slower():
    """A 20 Hz stream, a depth model of 0.25 s a frame: the controller steps on every frame
    (~20 Hz), the depth network at its own ~4 Hz; in the sequential loop both run at ~4 Hz."""
    fps, n = 20.0, 50
    rates = {}
    for mode in ("every", "newest"):
        out = StringIO()
        tracking = body_tracking()
        summary = run(
            SlowModel(0.25),
            NewestFrameSource(Frames(n, fps), pace=True),
            options=RunnerOptions(log_every=0, depth_rate=mode),
            out=out,
            tracking=tracking,
        )
        live, lines = summary.live, lines_of(out)
        assert live["depth_rate"] == mode and summary.end_reason == "end of frames"
        rates[mode] = live
        if mode == "every":
            assert all("depth_frame" not in line for line in lines)
            continue
        # every delivered frame has a line and a controller step; the worker skipped frames
        assert len(lines) == summary.frames_processed == live["control_steps"] >= 0.8 * n
        assert live["depth_skipped"] > 0
        assert live["depth_frames_taken"] + live["depth_skipped"] == live["depth_frames_offered"]
        with_depth = [line for line in lines if line["depth_frame"] is not None]
        assert len(with_depth) >= 0.6 * len(lines)
        for line in lines:
            (box,) = line["boxes"]
            # the yaw from this frame's box (shifted a pixel a frame), with or without a depth map
            assert box["box"][0] == BOX[0] + line["frame"] % 20 and box["bearing"] is not None
            if line["control"]["mode"] == "TRACK":
                assert line["control"]["psi_r"] == pytest.approx(math.radians(box["bearing"]), abs=1e-4)
            if line["depth_frame"] is None:
                assert box["distance"] is None and box["distance_note"] == "no depth map yet"
                continue
            # the distance from the newest depth map: the map of frame depth_frame, an older one
            k = line["depth_frame"]
            assert k <= line["frame"] and line["depth_age_ms"] >= 0
            assert box["distance"] == pytest.approx(0.5 + (k % 64) / 32.0, abs=1e-4)
        ages = [line["depth_age_ms"] for line in with_depth]
        assert max(ages) > 0 and live["depth_age_ms_max"] == pytest.approx(max(ages))
    newest, every = rates["newest"], rates["every"]
    assert newest["control_hz"] >= 0.6 * fps  # generous: shared 2-core machines
    assert newest["control_hz"] >= 2.0 * newest["depth_hz"]
    assert newest["control_hz"] >= 2.0 * every["control_hz"]
    assert every["control_hz"] == pytest.approx(every["depth_hz"], rel=0.2)
    assert newest["detector_hz"] == pytest.approx(newest["control_hz"], rel=0.05)


def test_setpoints_stream_at_their_own_rate_beside_both_loops():
    """The adapter's sender thread keeps --setpoint-hz whatever the depth or control rate."""
    adapter = open_drone("none", setpoint_hz=25.0)
    flight = Flight(adapter, SafetyConfig(), on_exit="land")
    flight.connect()
    tracking = body_tracking(flight=flight)
    flight.start()
    summary = run(
        SlowModel(0.3),
        NewestFrameSource(Frames(30, 15.0), pace=True),
        options=RunnerOptions(log_every=0, depth_rate="newest"),
        out=StringIO(),
        tracking=tracking,
    )
    live = summary.live
    assert 0.6 * 25.0 <= live["setpoint_hz"] <= 1.2 * 25.0
    assert live["setpoint_hz"] > 2.0 * live["depth_hz"] and summary.setpoints_sent > 0
    assert live["control_hz"] > 2.0 * live["depth_hz"]


def test_every_is_the_default_for_in_order_sources_and_keeps_the_lines(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((H, W, 3), 8 * i, np.uint8))
    runs = []
    for mode in (None, "every"):
        out = StringIO()
        summary = run(
            SlowModel(0.0), FolderSource(folder), options=RunnerOptions(log_every=0, depth_rate=mode), out=out
        )
        assert "depth_rate" not in summary.live and summary.live == {}  # a plain depth run, as before
        runs.append(
            [{k: v for k, v in line.items() if k not in ("latency_ms", "queue_ms")} for line in lines_of(out)]
        )
    assert runs[0] == runs[1] and len(runs[0]) == 4
    assert depth_rate(FolderSource(folder), RunnerOptions()) == "every"
    live_source = NewestFrameSource(FolderSource(folder), pace=True)
    assert depth_rate(live_source, RunnerOptions()) == "newest"
    assert depth_rate(live_source, RunnerOptions(pipeline=False)) == "every"
    with pytest.raises(ValueError, match="--depth-rate"):
        RunnerOptions(depth_rate="sometimes")
    with pytest.raises(ValueError, match="--pipeline off"):
        RunnerOptions(depth_rate="newest", pipeline=False)


def test_a_model_that_never_works_stops_the_multirate_loop():
    class Broken(SlowModel):
        def predict(self, image):
            time.sleep(0.01)
            raise RuntimeError("no kernel")

    with pytest.raises(ModelInputError, match="inference failed on the first 3 frames"):
        run(
            Broken(0.0),
            NewestFrameSource(Frames(200, 50.0), pace=True),
            options=RunnerOptions(log_every=0, depth_rate="newest"),
            out=StringIO(),
            log=StringIO(),
            tracking=body_tracking(),
        )
    deadline = time.perf_counter() + 5.0
    while any(t.name == "gs-depth" for t in threading.enumerate()) and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert not any(t.name == "gs-depth" for t in threading.enumerate())


def test_worker_takes_the_newest_item_and_counts_the_skipped():
    seen = []

    def work(item):
        time.sleep(0.05)
        seen.append(item)
        return item

    worker = NewestWorker(work, name="gs-test")
    worker.offer(0)
    time.sleep(0.01)  # the worker has taken 0
    for i in range(1, 6):
        worker.offer(i)  # 1..4 are replaced before the worker is free again
    deadline = time.perf_counter() + 5.0
    while worker.latest() != 5 and time.perf_counter() < deadline:
        time.sleep(0.01)
    worker.close()
    assert seen == [0, 5] and worker.replaced == 4 and worker.offered == 6 and worker.taken == 2

    def broken(item):
        raise RuntimeError("no kernel")

    worker = NewestWorker(broken, name="gs-test")
    worker.offer(1)
    time.sleep(0.2)
    with pytest.raises(RuntimeError, match="no kernel"):
        worker.latest()
    worker.close()


def test_cli_depth_rate(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    from depthnet.export.exporter import export_onnx
    from depthnet.models import build_model

    torch.manual_seed(0)
    model = tmp_path / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), model)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(6):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((H, W, 3), 20 * i, np.uint8))
    base = ["--model", str(model), "--source", str(folder), "--log-every", "0"]
    out, summary = tmp_path / "out.jsonl", tmp_path / "summary.json"
    files = ["--out", str(out), "--summary", str(summary)]
    # a folder played in real time: auto is newest
    assert main([*base, "--realtime", "--fps", "10", "--control", *files]) == 0
    lines = [json.loads(t) for t in out.read_text().splitlines()]
    live = json.loads(summary.read_text())["live"]
    assert live["depth_rate"] == "newest" and live["control_steps"] == len(lines) >= 3
    assert all("depth_frame" in line and "control" in line for line in lines)
    assert all(live[k] > 0 for k in ("detector_hz", "depth_hz", "control_hz")) and live["setpoint_hz"] is None
    assert main([*base, "--control", *files]) == 0  # a folder read in order: every
    assert json.loads(summary.read_text())["live"]["depth_rate"] == "every"
    assert main([*base, "--depth-rate", "newest", *files]) == 0  # asked for, also without a controller
    live = json.loads(summary.read_text())["live"]
    assert live["depth_rate"] == "newest" and live["control_hz"] is None
    assert len(out.read_text().splitlines()) == 6
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([*base, "--depth-rate", "sometimes"])
    assert e.value.code == 2 and "--depth-rate" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*base, "--depth-rate", "newest", "--pipeline", "off"])
    assert e.value.code == 2 and "--pipeline off" in capsys.readouterr().err


def test_newest_loop_runs_the_tracker_on_every_frame():
    """The multi-rate loop's boxes get their track ids as the sequential loop's do: one person,
    one confirmed track, followed from acquisition."""
    from depthnet.follow.tracker import ByteTracker, TrackerConfig

    out = StringIO()
    tracking = body_tracking(tracker=ByteTracker(TrackerConfig()))
    summary = run(
        SlowModel(0.05),
        NewestFrameSource(Frames(20, 20.0), pace=True),
        options=RunnerOptions(log_every=0, depth_rate="newest"),
        out=out,
        tracking=tracking,
    )
    lines = lines_of(out)
    assert summary.live["depth_rate"] == "newest" and len(lines) >= 10
    ids = {box.get("track_id") for line in lines[3:] for box in line["boxes"]}
    assert len(ids) == 1 and None not in ids  # confirmed after its first frames, never renumbered
    assert summary.live["identity_switches"] == 0
