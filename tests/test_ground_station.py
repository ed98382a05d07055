"""Ground-station runner on small generated inputs (depthnet_b0 exported to ONNX, 64x96 frames):
a video file, an image folder with a corrupt frame and out-of-frame boxes, the synthetic
source with scale recovery, the boxes file validation and the never-twice correction rule
(the correction of the read-out distances: tests/test_deploy_correction.py)."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from depthnet.calibration import LinearCorrection
from depthnet.distance import box_distance
from depthnet.errors import ModelInputError
from depthnet.export.exporter import export_onnx
from depthnet.follow.types import Detection
from depthnet.models import build_model
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.station.boxes import BoxesFileError, BoxIndex
from depthnet.station.runner import RunnerOptions, resolve_correction, run
from depthnet.station.sources import CaptureSource, FolderSource, Frame, FrameSource, SyntheticSource
from depthnet.synthetic import render_scene

ROOT = Path(__file__).resolve().parents[1]
H, W = 64, 96
OUT_KEYS = {"frame", "timestamp", "latency_ms", "boxes"}
BOX_KEYS = {"label", "score", "box", "distance", "horizontal_distance", "bearing"}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.manual_seed(0)
    net = build_model("depthnet_b0").eval()
    d = tmp_path_factory.mktemp("gs")
    plain, frame = d / "plain.onnx", d / "frame.onnx"
    export_onnx(net, plain)
    export_onnx(net, frame, embed_preprocessing=True, correction=LinearCorrection(0.2, 1.05))
    return plain, frame


def cli_main(argv: list[str]) -> int:
    """export/ground_station.py's main(), loaded from its file (export/ is not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("ground_station_cli", ROOT / "export" / "ground_station.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(argv)


def frames(n: int, h: int = H, w: int = W) -> list[np.ndarray]:
    return [np.ascontiguousarray(render_scene(i, h, w)[0][:, :, ::-1]) for i in range(n)]


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def check_schema(lines: list[dict]) -> None:
    for line in lines:
        assert OUT_KEYS <= set(line)
        assert isinstance(line["frame"], int) and line["latency_ms"] > 0
        for b in line["boxes"]:
            assert BOX_KEYS <= set(b) and len(b["box"]) == 4
            for key in ("distance", "horizontal_distance", "bearing"):
                assert b[key] is None or math.isfinite(b[key])


def write_video(path: Path, n: int, fps: float) -> Path:
    """An MJPG .avi of `n` synthetic HxW frames."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    for f in frames(n):
        writer.write(f)
    writer.release()
    return path


def write_boxes(path: Path, lines: list) -> Path:
    path.write_text("\n".join(line if isinstance(line, str) else json.dumps(line) for line in lines) + "\n")
    return path


def test_runner_on_video_file(models, tmp_path):
    plain, _ = models
    video = write_video(tmp_path / "in.avi", 4, fps=30)
    boxes = write_boxes(
        tmp_path / "boxes.jsonl",
        [
            {
                "frame": 1,
                "boxes": [{"x1": 10, "y1": 10, "x2": 50, "y2": 60, "label": "person", "score": 0.9}],
            },
            {
                "timestamp": 3 / 30,
                "boxes": [{"x1": 40, "y1": 5, "x2": 90, "y2": 40, "label": "person", "score": 0.8}],
            },
        ],
    )
    out = tmp_path / "out.jsonl"
    rc = cli_main(
        [
            "--model",
            str(plain),
            "--source",
            str(video),
            "--boxes",
            str(boxes),
            "--pitch",
            "20",
            "--mount-offset",
            "10",
            "--focal",
            "100",
            "--out",
            str(out),
            "--video",
            str(tmp_path / "depth.avi"),
            "--summary",
            str(tmp_path / "s.json"),
        ]
    )
    assert rc == 0
    lines = read_jsonl(out)
    check_schema(lines)
    assert [line["frame"] for line in lines] == [0, 1, 2, 3]
    assert (
        lines[0]["boxes"] == [] and len(lines[1]["boxes"]) == 1 and len(lines[3]["boxes"]) == 1
    )  # frame and timestamp keys
    b = lines[1]["boxes"][0]
    assert b["distance"] > 0 and b["horizontal_distance"] == pytest.approx(
        b["distance"] * math.cos(math.radians(30)), abs=1e-3
    )
    assert b["bearing"] == pytest.approx(math.degrees(math.atan2(W / 2 - 30, 100)), abs=1e-3)
    summary = json.loads((tmp_path / "s.json").read_text())
    assert (
        summary["frames_received"] == 4
        and summary["frames_processed"] == 4
        and summary["frames_skipped"] == 0
    )
    assert summary["data_utilisation"] == 1.0 and summary["publication_rate_hz"] > 0
    assert summary["latency_ms_p50"] <= summary["latency_ms_p90"] <= summary["latency_ms_p99"]
    cap = cv2.VideoCapture(str(tmp_path / "depth.avi"))
    ok, vis = cap.read()
    assert ok and vis.shape == (H, 2 * W, 3)  # [frame | colourised depth]


def corrupt_video_frame(path: Path, index: int) -> Path:
    """Zero the index-th JPEG (SOI to EOI) in an MJPG .avi, container intact: that frame no longer decodes."""
    import re

    data = bytearray(path.read_bytes())
    start = [m.start() for m in re.finditer(b"\xff\xd8\xff", data)][index]
    end = data.index(b"\xff\xd9", start) + 2
    data[start:end] = bytes(end - start)
    path.write_bytes(data)
    return path


def test_runner_on_video_with_corrupt_frame_and_out_of_frame_boxes(models, tmp_path):
    """A corrupt frame inside a video file is skipped and counted, the file still ends as
    "end of video" (not "stream lost"), and boxes partly or far outside the frame are clipped,
    in the JSON lines and in the depth video."""
    plain, _ = models
    video = corrupt_video_frame(write_video(tmp_path / "in.avi", 6, fps=30), 2)
    boxes = write_boxes(
        tmp_path / "boxes.jsonl",
        [
            {
                "frame": 1,
                "boxes": [
                    {"x1": 60, "y1": -20, "x2": 140, "y2": 40},  # partly outside
                    {"x1": 10, "y1": 10, "x2": 1e10, "y2": 50},  # far outside int32 for the drawing
                    {"x1": 200, "y1": 200, "x2": 300, "y2": 300},
                ],
            },  # entirely outside
        ],
    )
    out, summary_path = tmp_path / "out.jsonl", tmp_path / "s.json"
    rc = cli_main(
        [
            "--model",
            str(plain),
            "--source",
            str(video),
            "--boxes",
            str(boxes),
            "--out",
            str(out),
            "--video",
            str(tmp_path / "depth.avi"),
            "--summary",
            str(summary_path),
        ]
    )
    assert rc == 0
    lines = read_jsonl(out)
    check_schema(lines)
    assert [line["frame"] for line in lines] == [0, 1, 3, 4, 5]
    partly, far, outside = lines[1]["boxes"]
    assert partly["distance"] is not None and far["distance"] is not None
    assert outside["distance"] is None and outside["bearing"] is None
    summary = json.loads(summary_path.read_text())
    assert summary["end_reason"] == "end of video"
    assert (
        summary["frames_received"] == 6
        and summary["frames_skipped"] == 1
        and summary["skip_reasons"] == {"unreadable": 1}
    )
    assert summary["video_errors"] == 0
    cap = cv2.VideoCapture(str(tmp_path / "depth.avi"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5


def test_max_frames_does_not_read_past_the_limit(models):
    """A live source is not asked for one more frame than --max-frames (it could block)."""
    plain, _ = models
    pulled = []

    class Live(FrameSource):
        name, fps = "live", 30.0

        def __iter__(self):
            for i, image in enumerate(frames(5)):
                pulled.append(i)
                yield Frame(i, i / 30, image)

    summary = run(OnnxDepthModel(plain), Live(), options=RunnerOptions(max_frames=2, log_every=0))
    assert summary.frames_processed == 2 and pulled == [0, 1] and summary.end_reason == "max frames (2)"


def test_runner_on_folder_with_corrupt_frame_and_bad_boxes(models, tmp_path):
    plain, _ = models
    folder = tmp_path / "frames"
    folder.mkdir()
    imgs = frames(3)
    cv2.imwrite(str(folder / "000.png"), imgs[0])
    (folder / "001.jpg").write_bytes(b"\xff\xd8 garbage, not a jpeg")
    cv2.imwrite(str(folder / "002.png"), imgs[1])
    cv2.imwrite(
        str(folder / "003.png"), cv2.resize(imgs[2], (100, 70))
    )  # not a multiple of 32: resized and back
    boxes = write_boxes(
        tmp_path / "boxes.jsonl",
        [
            {
                "frame": 0,
                "boxes": [
                    {"x1": 10, "y1": 10, "x2": 40, "y2": 50, "label": "person", "score": 0.9},
                    {"x1": 70, "y1": -30, "x2": 140, "y2": 30, "label": "partly out"},
                    {"x1": 200, "y1": 200, "x2": 260, "y2": 260, "label": "outside"},
                    {"x1": 30, "y1": 30, "x2": 30, "y2": 50, "label": "empty"},
                ],
            },
            {"frame": 3, "boxes": [{"x1": 0, "y1": 0, "x2": 100, "y2": 70}]},
        ],
    )
    model = OnnxDepthModel(plain)
    out = tmp_path / "out.jsonl"
    with out.open("w") as f:
        summary = run(
            model, FolderSource(folder), boxes=BoxIndex.load(boxes), out=f, options=RunnerOptions(log_every=0)
        )
    lines = read_jsonl(out)
    check_schema(lines)
    assert [line["frame"] for line in lines] == [0, 2, 3]  # the corrupt frame 1 has no line
    assert summary.frames_received == 4 and summary.frames_processed == 3 and summary.frames_skipped == 1
    assert summary.skip_reasons == {"unreadable": 1} and summary.data_utilisation == pytest.approx(0.75)
    inside, partly, outside, empty = lines[0]["boxes"]
    assert inside["distance"] is not None and partly["distance"] is not None  # clipped to the frame
    assert partly["box"] == [70.0, -30.0, 140.0, 30.0]  # reported as given
    for b in (outside, empty):
        assert b["distance"] is None and b["horizontal_distance"] is None and b["bearing"] is None
    assert summary.boxes == 5 and summary.boxes_without_distance == 2
    # the partly-out box reads the same pixels as the box clipped by hand
    depth = model.predict(imgs[0])
    assert partly["distance"] == pytest.approx(box_distance(depth, (70, 0, 96, 30)), abs=1e-3)
    assert lines[2]["boxes"][0]["distance"] is not None  # 70x100 frame


class StubSource(FrameSource):
    """What a flaky VideoCapture delivers: None frames, an empty array, a grey frame."""

    name = "stub"

    def __init__(self, images):
        self.images = images

    def __iter__(self):
        from depthnet.station.sources import as_bgr

        for i, raw in enumerate(self.images):
            image, reason = as_bgr(raw)
            yield Frame(i, i / 30, image, reason)
        self.end_reason = "stream lost"


def test_bad_frames_are_skipped_and_counted(models):
    plain, _ = models
    good = frames(1)[0]
    source = StubSource(
        [good, None, np.zeros((0, 0, 3), np.uint8), cv2.cvtColor(good, cv2.COLOR_BGR2GRAY), good]
    )
    summary = run(OnnxDepthModel(plain), source, options=RunnerOptions(log_every=0))
    assert summary.frames_received == 5 and summary.frames_processed == 3
    assert summary.skip_reasons == {"unreadable": 1, "empty": 1} and summary.end_reason == "stream lost"


def test_inference_error_on_one_frame_does_not_stop_the_runner(models):
    plain, _ = models
    model = OnnxDepthModel(plain)
    real_predict = model.predict
    calls = {"n": 0}

    def flaky(frame):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("decoder glitch")
        return real_predict(frame)

    model.predict = flaky
    summary = run(model, StubSource(frames(3)), options=RunnerOptions(log_every=0))
    assert summary.frames_processed == 2 and summary.skip_reasons == {"inference_error": 1}


def test_video_capture_end_of_file(tmp_path):
    video = write_video(tmp_path / "v.avi", 2, fps=10)
    src = CaptureSource(str(video))
    got = list(src)
    assert (
        [f.image is not None for f in got] == [True, True]
        and src.end_reason == "end of video"
        and src.fps == 10
    )


def test_synthetic_source_with_scale_and_stored_correction(models, tmp_path):
    _, frame_model = models
    model = OnnxDepthModel(frame_model)
    assert model.meta.embedded_preprocessing and model.meta.correction == LinearCorrection(0.2, 1.05)
    assert not model.meta.correction_in_graph
    out = tmp_path / "syn.jsonl"
    with out.open("w") as f:
        summary = run(
            model, SyntheticSource(2, H, W), out=f, options=RunnerOptions(camera_height=1.0, log_every=0)
        )
    lines = read_jsonl(out)
    check_schema(lines)
    assert len(lines) == 2 and all("scale" in line for line in lines)
    assert sum(len(line["boxes"]) for line in lines) > 0  # the synthetic rooms' visible blocks
    assert all("gt_distance" in b for line in lines for b in line["boxes"])
    scales = [line["scale"] for line in lines if line["scale"] is not None]
    assert all(s > 0 for s in scales) and summary.scale_frames == len(scales)
    assert summary.scale_recovery and "model's metadata" in summary.correction


def test_correction_is_never_applied_twice(models, tmp_path):
    plain, frame_model = models
    stored = OnnxDepthModel(frame_model)  # exported with calibration: coefficients in the metadata
    assert resolve_correction(stored, None)[0] == LinearCorrection(0.2, 1.05)
    same, desc = resolve_correction(stored, LinearCorrection(0.2, 1.05))
    assert same == LinearCorrection(0.2, 1.05) and "not applied again" in desc  # once, not twice
    with pytest.raises(ValueError, match="correct twice"):
        resolve_correction(stored, LinearCorrection(1.29, -0.89))
    host = LinearCorrection(0.5, 2.0)
    model = OnnxDepthModel(plain)
    assert resolve_correction(model, host)[0] is host
    box = [{"frame": 0, "boxes": [{"x1": 10, "y1": 10, "x2": 60, "y2": 50}]}]
    index = BoxIndex.load(write_boxes(tmp_path / "b.jsonl", box))
    raw = run(
        model, StubSource(frames(1)), boxes=index, out=(o1 := _Sink()), options=RunnerOptions(log_every=0)
    )
    cor = run(
        model,
        StubSource(frames(1)),
        boxes=index,
        out=(o2 := _Sink()),
        options=RunnerOptions(correction=host, log_every=0),
    )
    assert raw.frames_processed == cor.frames_processed == 1
    d_raw, d_cor = o1.lines[0]["boxes"][0]["distance"], o2.lines[0]["boxes"][0]["distance"]
    assert d_cor == pytest.approx(0.5 + 2.0 * d_raw, abs=1e-3)


class _Sink:
    def __init__(self):
        self.lines = []

    def write(self, text):
        self.lines += [json.loads(t) for t in text.splitlines() if t.strip()]

    def flush(self):
        pass


@pytest.mark.parametrize(
    "line, message",
    [
        ("{not json", "not valid JSON"),
        ('{"frame": 1, "boxes": [{"x1": 1, "y1": 2, "x2": 3}]}', "missing y2"),
        ('{"frame": -1, "boxes": []}', "non-negative integer"),
        ('{"boxes": []}', "'frame'"),
        ('{"frame": 2, "boxes": [{"x1": "a", "y1": 2, "x2": 3, "y2": 4}]}', "x1 must be a finite number"),
        ('{"frame": 2, "boxes": {"x1": 1}}', "'boxes' must be a list"),
    ],
)
def test_bad_boxes_lines_name_file_and_line(tmp_path, line, message):
    path = write_boxes(tmp_path / "boxes.jsonl", ['{"frame": 0, "boxes": []}', line])
    with pytest.raises(BoxesFileError, match=message) as err:
        BoxIndex.load(path)
    assert f"{path}:2" in str(err.value)


@pytest.mark.parametrize(
    "option, value",
    [
        ("--focal", "0"),
        ("--camera-height", "-1.5"),
        ("--fps", "0"),
        ("--box-tolerance", "-0.1"),
        ("--max-frames", "-1"),
        ("--pitch", "nan"),
        ("--depth-range", "inf"),
        ("--threads", "1.5"),
    ],
)
def test_out_of_range_options_are_usage_errors(models, option, value, capsys):
    plain, _ = models
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["--model", str(plain), "--source", "synthetic", option, value])
    assert exit_info.value.code == 2 and option in capsys.readouterr().err


def test_null_label_reads_as_object(tmp_path):
    path = write_boxes(
        tmp_path / "boxes.jsonl",
        [{"frame": 0, "boxes": [{"x1": 1, "y1": 2, "x2": 3, "y2": 4, "label": None}]}],
    )
    assert BoxIndex.load(path).lookup(0, None)[0].label == "object"


def test_model_without_depthnet_metadata_is_refused(tmp_path):
    path = tmp_path / "other.onnx"
    with warnings.catch_warnings():  # the legacy exporter's deprecation notice (torch >= 2.9)
        warnings.simplefilter("ignore")
        torch.onnx.export(
            torch.nn.Conv2d(3, 1, 1), (torch.randn(1, 3, 32, 32),), str(path), dynamo=False, opset_version=17
        )
    with pytest.raises(ModelInputError, match="not a depthnet export"):
        OnnxDepthModel(path)
    assert cli_main(["--model", str(path), "--source", "synthetic", "--max-frames", "1"]) == 2


@pytest.fixture()
def http_video(tmp_path):
    """A 6-frame MJPG clip served over HTTP from this process: a real stream URL for OpenCV."""
    import functools
    import http.server
    import threading

    write_video(tmp_path / "clip.avi", 6, fps=10)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Quiet, directory=str(tmp_path))
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/clip.avi"
    server.shutdown()
    server.server_close()


def test_runner_on_stream_url_ends_cleanly_when_the_stream_is_lost(models, tmp_path, http_video):
    plain, _ = models
    out, summary_path = tmp_path / "out.jsonl", tmp_path / "s.json"
    rc = cli_main(
        ["--model", str(plain), "--source", http_video, "--out", str(out), "--summary", str(summary_path)]
    )
    assert rc == 0
    lines = read_jsonl(out)
    check_schema(lines)
    assert [line["frame"] for line in lines] == list(range(6))
    stamps = [line["timestamp"] for line in lines]
    assert stamps == sorted(stamps) and stamps[0] >= 0  # live source: seconds since the start
    summary = json.loads(summary_path.read_text())
    assert summary["frames_processed"] == 6
    assert summary["end_reason"].startswith("stream lost")


def test_runner_on_a_checkpoint_in_bf16(tmp_path):
    from depthnet.checkpoint import model_checkpoint, save_checkpoint

    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "m.pt", model_checkpoint(build_model("depthnet_b0")))
    out, summary_path = tmp_path / "out.jsonl", tmp_path / "s.json"
    rc = cli_main(
        [
            "--model",
            str(ckpt),
            "--precision",
            "bf16",
            "--source",
            "synthetic",
            "--synthetic-size",
            "64x96",
            "--max-frames",
            "2",
            "--out",
            str(out),
            "--summary",
            str(summary_path),
        ]
    )
    assert rc == 0
    lines = read_jsonl(out)
    check_schema(lines)
    assert len(lines) == 2 and sum(len(line["boxes"]) for line in lines) > 0
    summary = json.loads(summary_path.read_text())
    assert (
        summary["frames_processed"] == 2
        and "bf16" in summary["model"]
        and "PyTorch" in " ".join(summary["providers"])
    )
    assert (
        cli_main(
            ["--model", str(ckpt), "--provider", "tensorrt", "--source", "synthetic", "--max-frames", "1"]
        )
        == 2
    )


class KnownDepth:
    """A model stub whose depth map is given: the read-outs can be checked by hand."""

    def __init__(self, depth: np.ndarray) -> None:
        self.depth = depth
        self.meta = SimpleNamespace(correction=None, model_name="known", precision="fp32", max_depth=10.0)
        self.path, self.providers = Path("known.onnx"), ["stub"]

    def predict(self, frame: np.ndarray) -> np.ndarray:
        return self.depth.copy()


class KnownSource(FrameSource):
    """One frame with its own box and a ground-truth depth (like the synthetic source)."""

    name = "known"

    def __init__(self, box, gt_depth: np.ndarray) -> None:
        self.box, self.gt_depth = box, gt_depth

    def __iter__(self):
        yield Frame(0, 0.0, frames(1)[0], None, [Detection(self.box)], self.gt_depth)


def test_readout_methods_on_a_known_depth_map():
    """--readout picks depthnet.distance.box_distance's method, for the distance and gt_distance."""
    rows, cols = np.arange(H)[:, None], np.arange(W)[None, :]
    depth = (1.0 + 0.001 * rows**2 + 0.001 * cols).astype(np.float32)  # skewed: mean != median
    gt = 2.0 * depth
    box = (10.0, 20.0, 30.0, 40.0)  # columns 10..29, rows 20..39
    patch, gt_patch = depth[20:40, 10:30].astype(np.float64), gt[20:40, 10:30].astype(np.float64)
    expected = {
        "d_min": (patch.min(), gt_patch.min()),
        "d_avg": (patch.mean(), gt_patch.mean()),
        "d_median": (np.median(patch), np.median(gt_patch)),
        "17pt": (box_distance(depth, box, "17pt"), box_distance(gt, box, "17pt")),
    }
    assert expected["d_min"][0] == pytest.approx(1.0 + 0.001 * 20**2 + 0.001 * 10)
    for method, (d, d_gt) in expected.items():
        sink = _Sink()
        summary = run(
            KnownDepth(depth),
            KnownSource(box, gt),
            out=sink,
            options=RunnerOptions(readout=method, log_every=0),
        )
        (rec,) = sink.lines[0]["boxes"]
        assert rec["distance"] == pytest.approx(d, abs=1e-4), method
        assert rec["gt_distance"] == pytest.approx(d_gt, abs=1e-4), method
        assert summary.readout == method and f"read-out {method}" in summary.text()
    assert len({round(d, 4) for d, _ in expected.values()}) == 4  # four different answers
    with pytest.raises(ValueError, match="readout must be one of"):
        RunnerOptions(readout="d_max")


def test_readout_option_of_the_cli(models, tmp_path, capsys):
    plain, _ = models
    folder = tmp_path / "frames"
    folder.mkdir()
    image = frames(1)[0]
    cv2.imwrite(str(folder / "000.png"), image)
    box = {"x1": 10, "y1": 10, "x2": 50, "y2": 60}
    boxes = write_boxes(tmp_path / "boxes.jsonl", [{"frame": 0, "boxes": [box]}])
    out, summary_path = tmp_path / "out.jsonl", tmp_path / "s.json"
    argv = ["--model", str(plain), "--source", str(folder), "--boxes", str(boxes), "--out", str(out),
            "--backend", "onnxruntime", "--precision", "fp32"]  # the reference below: ORT fp32  # fmt: skip
    assert cli_main(argv + ["--readout", "d_median", "--summary", str(summary_path)]) == 0
    depth = OnnxDepthModel(plain).predict(image)
    (rec,) = read_jsonl(out)[0]["boxes"]
    assert rec["distance"] == pytest.approx(box_distance(depth, (10, 10, 50, 60), "d_median"), abs=1e-4)
    assert json.loads(summary_path.read_text())["readout"] == "d_median"
    assert cli_main(argv + ["--summary", str(summary_path)]) == 0
    assert json.loads(summary_path.read_text())["readout"] == "17pt"  # the default
    with pytest.raises(SystemExit) as exit_info:
        cli_main(argv + ["--readout", "d_max"])
    assert exit_info.value.code == 2 and "--readout" in capsys.readouterr().err
