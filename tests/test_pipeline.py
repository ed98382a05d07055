"""The ground station's overlapped loop (`depthnet.station.pipeline`): the same lines as the
sequential loop on in-order sources, a publication rate that reaches 1 / inference time on a
stream faster than the model, the detector beside the depth, errors raised in the caller."""

from __future__ import annotations

import json
import threading
import time
from io import StringIO
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from depthnet.errors import ModelInputError, OutputWriteError
from depthnet.export.exporter import export_onnx
from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.follow.types import Detection
from depthnet.models import build_model
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.station.cli import main
from depthnet.station.live import Tracking
from depthnet.station.pipeline import Handoff, HandoffClosed, Overlap
from depthnet.station.runner import RunnerOptions, pipelined, run
from depthnet.station.sources import (
    CaptureSource,
    FolderSource,
    Frame,
    FrameSource,
    NewestFrameSource,
    SyntheticSource,
)

H, W = 64, 96
TIMING_KEYS = ("latency_ms", "queue_ms", "detect_ms")


class SlowModel:
    """Depth from the frame's pixels after a fixed sleep; records when each call ran; raises on
    frames whose first pixel is ``fail_on``."""

    def __init__(self, delay: float = 0.0, fail_on: int | None = None):
        self.delay, self.fail_on = delay, fail_on
        self.meta = SimpleNamespace(model_name="slow", precision="fp32", correction=None, max_depth=10.0)
        self.path = Path("slow.onnx")
        self.providers = ["fake"]
        self.calls: list[tuple[float, float]] = []

    def predict(self, image):
        t0 = time.perf_counter()
        time.sleep(self.delay)
        if self.fail_on is not None and int(image[0, 0, 0]) == self.fail_on:
            raise RuntimeError("planted failure")
        depth = 0.5 + image[..., 1].astype(np.float32) / 32.0
        self.calls.append((t0, time.perf_counter()))
        return depth


class SlowDetector:
    """Two boxes whose place depends on the frame, after a fixed sleep; records its calls."""

    def __init__(self, delay: float = 0.0):
        self.delay = delay
        self.calls: list[tuple[float, float]] = []

    def __call__(self, image):
        t0 = time.perf_counter()
        time.sleep(self.delay)
        k = int(image[0, 0, 0]) % 20
        self.calls.append((t0, time.perf_counter()))
        return [
            Detection((2.0 + k, 4.0, 30.0 + k, 50.0), label="person", score=0.9),
            Detection((50.0, 10.0 + k, 90.0, 60.0), label="person", score=0.6),
        ]


class FastSource(FrameSource):
    """An in-order source that decodes a frame in ``decode_s`` seconds: faster than the model."""

    name = "fast"

    def __init__(self, n: int, decode_s: float):
        self.n, self.decode_s = n, decode_s

    def __iter__(self):
        for i in range(self.n):
            time.sleep(self.decode_s)
            image = np.full((H, W, 3), i % 256, np.uint8)
            yield Frame(i, i / self.fps, image, capture_time=time.perf_counter())
        self.end_reason = "end of fast source"


class SlowOut(StringIO):
    """An output stream whose every line takes ``delay`` seconds (a slow disk or socket)."""

    def __init__(self, delay: float):
        super().__init__()
        self.delay = delay

    def write(self, text):
        time.sleep(self.delay)
        return super().write(text)


class FakeCamera:
    """A cv2.VideoCapture stand-in delivering a frame every ``period`` seconds, for ever."""

    def __init__(self, period: float):
        self.period, self.n = period, 0

    def isOpened(self):  # noqa: N802 - the cv2 name
        return True

    def get(self, prop):
        return {cv2.CAP_PROP_FPS: 1.0 / self.period}.get(prop, 0.0)

    def read(self):
        time.sleep(self.period)
        self.n += 1
        return True, np.full((H, W, 3), self.n % 256, np.uint8)

    def release(self):
        pass


def lines_of(out: StringIO) -> list[dict]:
    return [json.loads(line) for line in out.getvalue().splitlines() if line.strip()]


def untimed(lines: list[dict]) -> list[dict]:
    return [{k: v for k, v in line.items() if k not in TIMING_KEYS} for line in lines]


def no_stage_threads_left() -> bool:
    deadline = time.perf_counter() + 5.0
    while time.perf_counter() < deadline:
        if not any(t.name.startswith("gs-") for t in threading.enumerate()):
            return True
        time.sleep(0.05)
    return False


@pytest.fixture()
def folder(tmp_path):
    path = tmp_path / "frames"
    path.mkdir()
    rng = np.random.default_rng(0)
    for i in range(9):
        image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        image[0, 0, 0] = 10 * i
        cv2.imwrite(str(path / f"{i:03d}.png"), image)
    (path / "004.png").write_bytes(b"not a png")  # a skipped frame in the middle
    return path


def test_handoff_is_bounded_and_closes():
    h = Handoff(1)
    h.put(1)
    started = threading.Event()
    done: list[float] = []

    def second_put():
        started.set()
        h.put(2)
        done.append(time.perf_counter())

    t = threading.Thread(target=second_put)
    t.start()
    started.wait()
    time.sleep(0.2)
    assert not done  # full: the producer waits
    t_get = time.perf_counter()
    assert h.get() == 1
    t.join(2.0)
    assert done and done[0] >= t_get and h.get() == 2
    h.put(3)
    h.close()
    assert h.get() == 3  # what was put before the close is still delivered
    with pytest.raises(HandoffClosed):
        h.get()
    with pytest.raises(HandoffClosed):
        h.put(4)
    with pytest.raises(ValueError):
        Handoff(0)


def test_overlap_runs_the_side_task_beside_the_main_one():
    overlap = Overlap("gs-test")
    t0 = time.perf_counter()
    assert overlap.run(lambda: time.sleep(0.2) or "depth", lambda: time.sleep(0.2)) == "depth"
    assert time.perf_counter() - t0 < 0.35  # 0.2 s, not 0.4 s
    with pytest.raises(KeyError):
        overlap.run(lambda: 1, lambda: {}["x"])  # the side task's error reaches the caller
    overlap.close()


def test_pipelined_folder_gives_the_sequential_lines(folder):
    """Skipped files, a failed inference, the detector's boxes and the controller's commands:
    the same lines in the same order, only the timing fields differ."""
    results = {}
    for mode in (False, True):
        out = StringIO()
        controller = TrackingController(ControllerConfig(frame="body", offset="bearing"))
        tracking = Tracking(detector=SlowDetector(0.005), controller=controller)
        summary = run(
            SlowModel(0.01, fail_on=60),
            FolderSource(folder),
            options=RunnerOptions(log_every=1, pipeline=mode),
            out=out,
            tracking=tracking,
            log=StringIO(),
        )
        results[mode] = (lines_of(out), summary)
    (seq, s_seq), (pipe, s_pipe) = results[False], results[True]
    assert not s_seq.pipeline and s_pipe.pipeline
    assert [line["file"] for line in seq] == [
        "000.png",
        "001.png",
        "002.png",
        "003.png",
        "005.png",
        "007.png",
        "008.png",
    ]
    assert untimed(pipe) == untimed(seq)
    assert all(line["boxes"] and "control" in line for line in pipe)
    for field in (
        "frames_received",
        "frames_processed",
        "frames_skipped",
        "skip_reasons",
        "boxes",
        "end_reason",
    ):
        assert getattr(s_pipe, field) == getattr(s_seq, field), field
    assert s_pipe.skip_reasons == {"unreadable": 1, "inference_error": 1}
    assert set(s_pipe.stage_ms) == {"read", "infer", "detect", "output"}
    assert s_pipe.stage_ms["infer"]["frames"] == 8 and s_pipe.stage_ms["output"]["frames"] == 7
    assert "stages      pipelined: read" in s_pipe.text()
    assert no_stage_threads_left()


@pytest.fixture(scope="module")
def onnx_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("pipe") / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


def test_pipelined_onnx_synthetic_gives_the_sequential_lines(onnx_model):
    """A real exported model on the synthetic rooms (their boxes, ground truth and scale)."""
    model = OnnxDepthModel(onnx_model, threads=1)
    runs = []
    for mode in (False, True):
        out = StringIO()
        opts = RunnerOptions(camera_height=1.2, log_every=0, pipeline=mode)
        run(model, SyntheticSource(4, H, W, seed=3), options=opts, out=out)
        runs.append(lines_of(out))
    assert len(runs[0]) == 4 and any(line["boxes"] for line in runs[0])
    assert untimed(runs[1]) == untimed(runs[0])


def test_publication_rate_reaches_the_inference_rate_on_a_fast_source():
    """Decode 10 ms + inference 40 ms + output 10 ms a frame: the sequential loop publishes at
    1 / 60 ms, the pipelined one at ~1 / 40 ms (>= 0.95 x 1 / inference time)."""
    ratios = {}
    for mode in (False, True):
        model = SlowModel(0.04)
        summary = run(
            model,
            FastSource(60, 0.01),
            options=RunnerOptions(log_every=0, pipeline=mode),
            out=SlowOut(0.01),
        )
        assert summary.frames_processed == 60 and summary.end_reason == "end of fast source"
        inference_s = float(np.mean([b - a for a, b in model.calls]))
        ratios[mode] = summary.publication_rate_hz * inference_s
        assert summary.rate_vs_inference == pytest.approx(ratios[mode], rel=0.05)
    assert ratios[False] < 0.85
    assert ratios[True] >= 0.95, ratios


def test_live_camera_is_pipelined_by_default_and_keeps_up():
    """A camera faster than the model: the inference stage takes the newest frame itself, the
    output of the previous frame runs meanwhile."""
    model = SlowModel(0.04)
    source = NewestFrameSource(CaptureSource("fake-camera", capture=FakeCamera(0.005)))
    assert pipelined(source, RunnerOptions()) and not pipelined(FastSource(1, 0), RunnerOptions())
    out = SlowOut(0.015)
    summary = run(
        model, source, options=RunnerOptions(max_frames=30, log_every=0, depth_rate="every"), out=out
    )
    lines = lines_of(out)
    assert summary.pipeline and len(lines) == 30 and summary.end_reason == "max frames (30)"
    frames = [line["frame"] for line in lines]
    assert frames == sorted(set(frames))
    assert summary.skip_reasons["stale"] == source.stats()["dropped"] > 0
    inference_s = float(np.mean([b - a for a, b in model.calls]))
    assert summary.publication_rate_hz * inference_s >= 0.95
    assert all(line["queue_ms"] < 40.0 for line in lines)  # the frame is fresh when the model takes it


def test_detector_runs_beside_the_depth_model():
    model, detector = SlowModel(0.04), SlowDetector(0.03)
    summary = run(
        model,
        FastSource(20, 0.0),
        options=RunnerOptions(log_every=0, pipeline=True),
        out=StringIO(),
        tracking=Tracking(detector=detector),
    )
    assert summary.frames_processed == 20 and len(detector.calls) == 20
    overlapping = sum(d0 < m1 and m0 < d1 for (m0, m1), (d0, d1) in zip(model.calls, detector.calls))
    assert overlapping == 20
    inference_s = float(np.mean([b - a for a, b in model.calls]))
    assert summary.publication_rate_hz * inference_s >= 0.9  # 40 ms a frame, not 70


def test_stage_errors_reach_the_caller():
    class Broken(SlowModel):
        def predict(self, image):
            raise RuntimeError("no kernel")

    with pytest.raises(ModelInputError, match="inference failed on the first 3 frames"):
        run(Broken(), FastSource(10, 0.0), options=RunnerOptions(log_every=0, pipeline=True), log=StringIO())
    assert no_stage_threads_left()

    class Full(StringIO):
        def write(self, text):
            raise OSError(28, "No space left on device")

    with pytest.raises(OutputWriteError, match="No space left"):
        run(SlowModel(), FastSource(10, 0.0), options=RunnerOptions(log_every=0, pipeline=True), out=Full())
    assert no_stage_threads_left()

    class Failing(FastSource):
        def __iter__(self):
            yield from list(super().__iter__())[:2]
            raise OSError("disk gone")

    with pytest.raises(OSError, match="disk gone"):
        run(SlowModel(), Failing(5, 0.0), options=RunnerOptions(log_every=0, pipeline=True), out=StringIO())
    assert no_stage_threads_left()


def test_cli_pipeline_flag(onnx_model, folder, tmp_path):
    def ground_station(mode):
        out, summary = tmp_path / f"{mode}.jsonl", tmp_path / f"{mode}.json"
        argv = ["--model", str(onnx_model), "--source", str(folder), "--pipeline", mode]
        assert main([*argv, "--out", str(out), "--summary", str(summary), "--log-every", "0"]) == 0
        lines = [json.loads(t) for t in out.read_text().splitlines() if t.strip()]
        return lines, json.loads(summary.read_text())

    (off, s_off), (on, s_on) = ground_station("off"), ground_station("on")
    assert not s_off["pipeline"] and s_on["pipeline"] and len(on) == 8
    assert untimed(on) == untimed(off)
    assert s_on["stage_ms"]["infer"]["frames"] == 8 and s_on["inference_hz"] > 0
    with pytest.raises(SystemExit):
        main(["--model", str(onnx_model), "--source", str(folder), "--pipeline", "maybe"])
