"""YoloDetector on tiny ONNX models that ignore their input and emit a planted YOLO output."""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from depthnet.runtime.detector import COCO_NAMES, DetectorError, YoloDetector, letterbox, output_layout

C = 80


class Planted(torch.nn.Module):
    """Returns a fixed tensor whatever the image (its value is multiplied by 0)."""

    def __init__(self, out: np.ndarray):
        super().__init__()
        self.register_buffer("out", torch.from_numpy(out.astype(np.float32)))

    def forward(self, images):
        return self.out + 0.0 * images[:, :1, :1, :1].sum()


def export(module, path: Path, side: int, dynamic: bool = False) -> Path:
    with warnings.catch_warnings():  # the legacy exporter's deprecation notice (torch >= 2.9)
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            (torch.zeros(1, 3, side, side),),
            str(path),
            dynamo=False,
            opset_version=17,
            input_names=["images"],
            output_names=["output0"],
            dynamic_axes={"images": {2: "h", 3: "w"}} if dynamic else None,
        )
    return path


# (cx, cy, w, h) in letterboxed input pixels, class id, score; as fractions of the input side
ROWS = [
    ((0.50, 0.47, 0.3125, 0.25), 0, 0.90),  # person A
    ((0.515, 0.47, 0.3125, 0.25), 0, 0.80),  # duplicate of A: NMS removes it
    ((0.15625, 0.625, 0.125, 0.1875), 0, 0.60),  # person B
    ((0.50, 0.47, 0.3125, 0.25), 2, 0.95),  # a car on A: class filter; class-aware NMS keeps it
    ((0.9375, 0.5, 0.15625, 0.125), 0, 0.50),  # person C, crosses the right border: clipped
    ((0.30, 0.30, 0.10, 0.10), 0, 0.20),  # below conf
]


def planted(layout: str, side: int, seed: int = 0) -> np.ndarray:
    """The raw output for ROWS plus 20 low-score noise rows, in the layout's shape."""
    rng = np.random.default_rng(seed)
    rows = []
    for (cx, cy, w, h), cid, score in ROWS:
        cls = np.zeros(C)
        if layout == "v5":
            cls[cid] = score / 0.95
            rows.append([cx * side, cy * side, w * side, h * side, 0.95, *cls])
        else:
            cls[cid] = score
            rows.append([cx * side, cy * side, w * side, h * side, *cls])
    if layout == "v5":  # a confident class with a low objectness: dropped
        cls = np.zeros(C)
        cls[0] = 0.9
        rows.append([0.7 * side, 0.2 * side, 0.1 * side, 0.1 * side, 0.1, *cls])
    for _ in range(20):
        box = list(rng.uniform(0.1, 0.9, 2) * side) + list(rng.uniform(0.05, 0.3, 2) * side)
        head = [rng.uniform(0.0, 0.2)] if layout == "v5" else []
        rows.append(box + head + list(rng.uniform(0.0, 0.2, C)))
    out = np.array(rows, dtype=np.float32)[None]
    return out if layout == "v5" else out.transpose(0, 2, 1).copy()


def expected(row, frame_hw, side):
    """A planted row's frame box by the letterbox inversion computed by hand."""
    h, w = frame_hw
    r = min(side / h, side / w)
    left = round((side - round(w * r)) / 2 - 0.1)
    top = round((side - round(h * r)) / 2 - 0.1)
    (cx, cy, bw, bh), _, _ = row
    cx, cy, bw, bh = cx * side, cy * side, bw * side, bh * side
    box = [
        (cx - bw / 2 - left) / r,
        (cy - bh / 2 - top) / r,
        (cx + bw / 2 - left) / r,
        (cy + bh / 2 - top) / r,
    ]
    return [min(max(box[0], 0), w), min(max(box[1], 0), h), min(max(box[2], 0), w), min(max(box[3], 0), h)]


@pytest.mark.parametrize("layout", ["v5", "v8"])
@pytest.mark.parametrize(("side", "frame_hw"), [(64, (48, 80)), (320, (240, 320))])
def test_planted_boxes_come_back_in_frame_pixels(tmp_path, layout, side, frame_hw):
    raw = planted(layout, side)
    assert output_layout(raw.shape) == (layout, C)
    path = export(Planted(raw), tmp_path / f"{layout}.onnx", side)
    det = YoloDetector(path)
    assert det.layout == layout and det.size == (side, side)
    frame = np.full((*frame_hw, 3), 90, np.uint8)

    persons = det.detect(frame)
    want = [ROWS[0], ROWS[2], ROWS[4]]  # by score; the duplicate, the car and the weak rows are gone
    assert [d.label for d in persons] == ["person"] * 3
    assert [d.score for d in persons] == pytest.approx([r[2] for r in want], abs=1e-5)
    for d, row in zip(persons, want):
        assert d.box == pytest.approx(expected(row, frame_hw, side), abs=1e-3)
    assert persons[2].box[2] == frame_hw[1]  # clipped to the frame

    everything = YoloDetector(path, classes=None).detect(frame)
    assert [d.label for d in everything] == ["car", "person", "person", "person"]
    assert everything[0].box == pytest.approx(expected(ROWS[3], frame_hw, side), abs=1e-3)
    strict = YoloDetector(path, conf=0.7).detect(frame)
    assert [d.score for d in strict] == pytest.approx([0.9], abs=1e-5)
    loose = YoloDetector(path, iou=0.99).detect(frame)  # the duplicate survives a lax NMS
    assert [d.score for d in loose] == pytest.approx([0.9, 0.8, 0.6, 0.5], abs=1e-5)


def test_letterbox_pads_centrally_with_114():
    img = np.zeros((48, 80, 3), np.uint8)
    out, r, pad = letterbox(img, (64, 64))
    assert out.shape == (64, 64, 3) and r == pytest.approx(0.8) and pad == (0.0, 13.0)
    assert (out[:13] == 114).all() and (out[13:51] == 0).all() and (out[51:] == 114).all()
    out, r, pad = letterbox(np.zeros((64, 32, 3), np.uint8), (64, 64))
    assert r == 1.0 and pad == (16.0, 0.0) and (out[:, :16] == 114).all()


def test_input_is_rgb_in_unit_range(tmp_path):
    det = YoloDetector(export(Planted(planted("v8", 64)), tmp_path / "m.onnx", 64))
    frame = np.zeros((64, 64, 3), np.uint8)
    frame[..., 0] = 255  # blue in BGR
    x, r, pad = det.preprocess(frame)
    assert x.shape == (1, 3, 64, 64) and x.dtype == np.float32
    assert x[0, 2].min() == 1.0 and x[0, :2].max() == 0.0  # blue is the last RGB channel


def test_dynamic_input_reads_as_640(tmp_path):
    path = export(Planted(planted("v8", 640)), tmp_path / "dyn.onnx", 64, dynamic=True)
    det = YoloDetector(path)
    assert det.size == (640, 640)
    got = det.detect(np.zeros((480, 640, 3), np.uint8))
    assert got[0].box == pytest.approx(expected(ROWS[0], (480, 640), 640), abs=1e-3)


def test_custom_classes_and_small_layouts(tmp_path):
    """Two classes, 3 anchors: no COCO size to go by, the shorter axis is the feature axis."""
    rows = np.array(
        [[32, 32, 10, 10, 0.1, 0.9], [10, 10, 4, 4, 0.8, 0.1], [50, 50, 4, 4, 0.1, 0.1]], np.float32
    )
    v8 = rows.T[None].copy()  # (1, 6, 3)
    assert output_layout(v8.shape) == ("v8", 2)
    assert output_layout((1, 8400, 7)) == ("v5", 2)
    det = YoloDetector(export(Planted(v8), tmp_path / "v8.onnx", 64), classes=None, names=("dummy", "dog"))
    got = det.detect(np.zeros((64, 64, 3), np.uint8))
    assert [(d.label, round(d.score, 5)) for d in got] == [("dog", 0.9), ("dummy", 0.8)]
    assert got[0].box == pytest.approx((27.0, 27.0, 37.0, 37.0))


def test_darknet_files_and_unknown_outputs_are_refused(tmp_path):
    for name in ("yolov3.cfg", "yolov3.weights"):
        with pytest.raises(DetectorError, match="convert the model to ONNX"):
            YoloDetector(tmp_path / name)
    with pytest.raises(DetectorError, match="no such detector model"):
        YoloDetector(tmp_path / "missing.onnx")
    bad = export(Planted(np.zeros((1, 4, 4), np.float32)), tmp_path / "bad.onnx", 64)
    with pytest.raises(DetectorError, match="unknown YOLO output shape"):
        YoloDetector(bad)
    flat = export(Planted(np.zeros((6, 85), np.float32)), tmp_path / "flat.onnx", 64)
    with pytest.raises(DetectorError, match="is not a YOLO output"):
        YoloDetector(flat)
    with pytest.raises(DetectorError, match="not available"):
        YoloDetector(
            export(Planted(planted("v8", 64)), tmp_path / "m.onnx", 64), providers=["NoSuchProvider"]
        )


def test_coco_names_and_torch_free_module():
    assert len(COCO_NAMES) == 80 and COCO_NAMES[0] == "person" and COCO_NAMES[2] == "car"
    assert COCO_NAMES[79] == "toothbrush"
    import depthnet.runtime.detector as mod

    tree = ast.parse(Path(mod.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if n.split(".")[0] == "torch"]


@pytest.mark.parametrize("layout", ["v5", "v8"])
def test_openvino_backend_gives_the_same_boxes(tmp_path, layout):
    """The same ONNX detector compiled by OpenVINO: the planted boxes, as ONNX Runtime gives them."""
    pytest.importorskip("openvino", reason="the [openvino] extra is not installed")
    side, frame_hw = 64, (48, 80)
    path = export(Planted(planted(layout, side)), tmp_path / f"{layout}.onnx", side)
    frame = np.full((*frame_hw, 3), 90, np.uint8)
    ort_dets = YoloDetector(path).detect(frame)
    ov = YoloDetector(path, backend="openvino")
    assert ov.layout == layout and ov.size == (side, side) and ov.backend == "openvino"
    ov_dets = ov.detect(frame)
    assert [d.label for d in ov_dets] == [d.label for d in ort_dets] == ["person"] * 3
    for a, b in zip(ov_dets, ort_dets, strict=True):
        assert a.box == pytest.approx(b.box, abs=1e-3) and a.score == pytest.approx(b.score, abs=1e-5)
    with pytest.raises(DetectorError, match="backend must be one of"):
        YoloDetector(path, backend="tensorflow")
