"""The linear correction D_c = c_o + c_s * D on the read-out distance (the network's paper, eq. 3):
exactly eq. 3 of the raw read-out for every read-out method, for c_s > 0 and c_s < 0 (the
paper's own 1.29 / -0.89) on frames deeper than 1.45 m; D_c <= 0 is a null distance with a
note, never a negative one or a missing box; the exported graph outputs the raw depth, and
models of earlier exports (correction in the graph) still give the same distances."""

from __future__ import annotations

import io
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import onnx
import pytest
import torch
from onnx import helper, numpy_helper

from depthnet.calibration import LinearCorrection
from depthnet.distance import BOX_METHODS, box_distance, horizontal_distance
from depthnet.errors import ModelInputError
from depthnet.export.exporter import export_onnx
from depthnet.follow.types import Detection
from depthnet.models import build_model
from depthnet.runtime.contract import read_metadata
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import Frame, FrameSource

H, W = 64, 96
PAPER = LinearCorrection(1.29, -0.89)  # D_c <= 0 for every read-out D >= 1.29 / 0.89 = 1.449 m
BOXES = [(0.0, 0.0, 40.0, 50.0), (50.0, 4.0, 90.0, 60.0), (0.0, 30.0, 30.0, 64.0)]


class KnownDepth:
    """A model stub whose raw depth map is given."""

    def __init__(self, depth: np.ndarray, correction=None) -> None:
        self.depth = depth.astype(np.float32)
        self.meta = SimpleNamespace(
            correction=correction, model_name="known", precision="fp32", max_depth=10.0
        )
        self.path, self.providers = Path("known.onnx"), ["stub"]

    def predict(self, frame: np.ndarray) -> np.ndarray:
        return self.depth.copy()


class OneFrame(FrameSource):
    name = "one"

    def __init__(self, boxes=BOXES, image=None) -> None:
        self.boxes = boxes
        self.image = image if image is not None else np.full((H, W, 3), 128, np.uint8)

    def __iter__(self):
        yield Frame(0, 0.0, self.image, None, [Detection(b) for b in self.boxes])


class Lines:
    def __init__(self) -> None:
        self.lines: list[dict] = []

    def write(self, text: str) -> None:
        self.lines += [json.loads(t) for t in text.splitlines() if t.strip()]

    def flush(self) -> None:
        pass


def depth_map(low: float, high: float) -> np.ndarray:
    """A skewed map from `low` to `high` metres: min, mean, median and the 17 points all differ."""
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    t = (rows / (H - 1)) ** 2 * 0.7 + (cols / (W - 1)) * 0.3
    return low + (high - low) * t


def records(model, correction, method: str, pitch: float = 20.0, log=None, source=None) -> list[dict]:
    sink = Lines()
    summary = run(
        model,
        source or OneFrame(),
        out=sink,
        log=log or io.StringIO(),
        options=RunnerOptions(
            correction=correction,
            correction_source="calib.yaml",
            readout=method,
            pitch_down_deg=pitch,
            log_every=0,
        ),
    )
    assert summary.frames_processed == 1
    (line,) = sink.lines
    assert len(line["boxes"]) == len(BOXES)  # never a silently missing box
    return line["boxes"]


def check_eq3(depth: np.ndarray, boxes: list[dict], correction, method: str, pitch: float = 20.0) -> int:
    """Every box: distance == c_o + c_s * (read-out of the raw map) when > 0, else null with a note.
    Returns how many boxes had a positive corrected distance."""
    positive = 0
    for rec, box in zip(boxes, BOXES):
        raw = box_distance(depth, box, method)
        expected = correction.c_o + correction.c_s * raw
        assert rec["raw_distance"] == pytest.approx(raw, abs=1e-4), method
        if expected > 0:
            positive += 1
            assert rec["distance"] == pytest.approx(expected, abs=1e-4), (method, box)
            assert rec["horizontal_distance"] == pytest.approx(horizontal_distance(expected, pitch), abs=1e-4)
            assert "distance_note" not in rec
        else:
            assert rec["distance"] is None and rec["horizontal_distance"] is None, (method, box, expected)
            assert rec["distance_note"].startswith("corrected distance <= 0"), rec
            assert rec["bearing"] is not None  # the box is there, only its distance is not
    return positive


@pytest.mark.parametrize("method", BOX_METHODS)
def test_paper_preset_on_frames_deeper_than_1_45_m(method):
    """c_s < 0 (the paper's preset) on a room deeper than 1.45 m everywhere: every corrected
    distance is <= 0, so every box is there with a null distance and a note, never negative."""
    depth = depth_map(1.6, 6.0)
    log = io.StringIO()
    boxes = records(KnownDepth(depth), PAPER, method, log=log)
    assert check_eq3(depth, boxes, PAPER, method) == 0
    assert "WARNING: calib.yaml" in log.getvalue() and "1.45 m" in log.getvalue()


@pytest.mark.parametrize("method", BOX_METHODS)
def test_negative_slope_is_eq3_of_the_read_out(method):
    """c_s < 0 where the raw map spans 0.5-4 m (pixels deeper than 1.45 m inside every box): each
    method reports c_o + c_s * (its read-out of the raw map), not a read-out of a corrected map
    whose deeper pixels went invalid."""
    depth = depth_map(0.5, 4.0)
    correction = LinearCorrection(1.29, -0.5)  # D_c > 0 for D < 2.58 m
    boxes = records(KnownDepth(depth), correction, method)
    assert check_eq3(depth, boxes, correction, method) >= 1


@pytest.mark.parametrize("method", BOX_METHODS)
@pytest.mark.parametrize("correction", [LinearCorrection(0.3, 1.2), LinearCorrection(-0.8, 1.3)])
def test_positive_slope_on_frames_deeper_than_1_45_m(method, correction):
    """c_s > 0: exactly eq. 3 of every read-out; with c_o < 0 the read-outs whose D_c <= 0 are
    null with a note (the nearest pixels are not silently dropped from d_min / d_median)."""
    depth = depth_map(0.5 if correction.c_o < 0 else 1.6, 6.0)
    boxes = records(KnownDepth(depth), correction, method)
    positive = check_eq3(depth, boxes, correction, method)
    assert positive >= 1
    if correction.c_o < 0 and method == "d_min":
        assert positive < len(BOXES)  # the 0.5 m corner: -0.8 + 1.3 * 0.5 < 0


def test_without_correction_null_distances_say_why():
    depth = depth_map(1.0, 3.0)
    depth[:, :30] = 0.0  # no valid depth left of column 30
    sink = Lines()
    source = OneFrame(boxes=[(0.0, 0.0, 20.0, 20.0), (200.0, 200.0, 300.0, 300.0), (40.0, 10.0, 60.0, 30.0)])
    summary = run(KnownDepth(depth), source, out=sink, options=RunnerOptions(log_every=0))
    no_depth, outside, ok = sink.lines[0]["boxes"]
    assert no_depth["distance"] is None and no_depth["distance_note"] == "no valid depth in the box"
    assert outside["distance"] is None and outside["distance_note"] == "box empty or outside the frame"
    assert ok["distance"] > 0 and "distance_note" not in ok and "raw_distance" not in ok
    assert summary.null_distance_reasons == {
        "no valid depth in the box": 1,
        "box empty or outside the frame": 1,
    }


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """B0 exported plainly, with the paper's calibration (stored), and as an earlier depthnet
    export wrote it: the correction c_o + c_s * D in the graph, ``correction_embedded=true``."""
    torch.manual_seed(0)
    net = build_model("depthnet_b0").eval()
    d = tmp_path_factory.mktemp("corr")
    plain, stored, legacy = d / "plain.onnx", d / "stored.onnx", d / "legacy.onnx"
    export_onnx(net, plain, embed_preprocessing=True)
    export_onnx(net, stored, embed_preprocessing=True, correction=PAPER)
    write_legacy(plain, legacy, LinearCorrection(0.4, 0.8))
    return net, plain, stored, legacy


def write_legacy(plain: Path, dst: Path, c: LinearCorrection) -> None:
    proto = onnx.load(str(plain))
    out = proto.graph.output[0].name
    for node in proto.graph.node:
        node.output[:] = ["depth_raw" if o == out else o for o in node.output]
    proto.graph.initializer.extend(
        [
            numpy_helper.from_array(np.array(c.c_s, np.float32), "legacy_c_s"),
            numpy_helper.from_array(np.array(c.c_o, np.float32), "legacy_c_o"),
        ]
    )
    proto.graph.node.extend(
        [
            helper.make_node("Mul", ["depth_raw", "legacy_c_s"], ["depth_scaled"]),
            helper.make_node("Add", ["depth_scaled", "legacy_c_o"], [out]),
        ]
    )
    props = {p.key: p.value for p in proto.metadata_props}
    props.update(correction_embedded="true", correction_c_o=str(c.c_o), correction_c_s=str(c.c_s))
    del proto.metadata_props[:]
    for key, value in props.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(dst))


def test_export_stores_the_calibration_and_outputs_the_raw_depth(exported):
    _, plain, stored, _ = exported
    meta = read_metadata(stored)
    assert not meta.correction_embedded and meta.correction == PAPER
    frame = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    np.testing.assert_allclose(
        OnnxDepthModel(stored).predict(frame), OnnxDepthModel(plain).predict(frame), atol=1e-6
    )


def test_ground_station_on_a_model_with_the_paper_calibration(exported):
    """A random B0 predicts ~5 m everywhere: with the paper's coefficients every read-out is
    deeper than 1.45 m, so every box has a null distance, a note and its raw read-out."""
    _, plain, stored, _ = exported
    frame = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    raw = OnnxDepthModel(plain).predict(frame)
    assert raw.min() > 1.45
    log = io.StringIO()
    boxes = records(OnnxDepthModel(stored), None, "d_median", log=log, source=OneFrame(image=frame))
    assert check_eq3(raw, boxes, PAPER, "d_median") == 0
    assert f"WARNING: {stored}" in log.getvalue()


def test_models_of_earlier_exports_keep_working(exported):
    """correction_embedded=true: the graph outputs D_c; predict undoes it, the runner corrects
    the read-outs once, so the distances equal those of a model that stores the calibration."""
    net, plain, _, legacy = exported
    c = LinearCorrection(0.4, 0.8)
    old = OnnxDepthModel(legacy)
    assert old.meta.correction_in_graph and old.meta.correction == c
    frame = np.random.default_rng(2).integers(0, 256, (H, W, 3), dtype=np.uint8)
    raw = OnnxDepthModel(plain).predict(frame)
    np.testing.assert_allclose(old.predict(frame), raw, rtol=1e-5, atol=1e-5)
    boxes = records(old, None, "17pt", source=OneFrame(image=frame))
    assert check_eq3(raw, boxes, c, "17pt") == len(BOXES)
    bad = legacy.with_name("legacy_cs0.onnx")
    write_legacy(plain, bad, LinearCorrection(1.0, 0.0))
    with pytest.raises(ModelInputError, match="c_s = 0"):
        OnnxDepthModel(bad)
