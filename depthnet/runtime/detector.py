"""YOLO person detector in the loop: an ultralytics-format ONNX model run with ONNX Runtime.

The pedestrian-following system pairs YOLO boxes with the depth map [Part 2 §3.1]; :class:`YoloDetector` turns one BGR frame into :class:`Detection` boxes in frame pixels.

Model contract (the ultralytics / YOLOv5 ONNX exports):

- input ``images`` (1, 3, H, W), RGB, float in [0, 1] (float16 for half exports); H and W are read
  from the model, a dynamic side counts as 640;
- one output, its layout recognised from the shape:
  YOLOv5 ``(1, N, 5 + C)`` rows (cx, cy, w, h, objectness, C class scores), score = obj * cls;
  YOLOv8 / YOLO11 ``(1, 4 + C, N)`` columns (cx, cy, w, h, C class scores), no objectness.
  N (8400 for v8 at 640x640, 25200 for v5) is not assumed; with C = 80 (COCO) the layout is
  unambiguous, otherwise the axis with fewer entries is taken as the feature axis (pass
  ``layout="v5"|"v8"`` to force it). ultralytics' YOLOv3u exports the v8 layout.
  End-to-end exports with NMS inside (``nms=True``, YOLOv10) are not supported.

Darknet models: OpenCV 5 removed the Darknet importer (``cv2.dnn.readNetFromDarknet``), so a
``.cfg`` / ``.weights`` pair must be converted to ONNX first, e.g. ultralytics' YOLOv3u
(``yolo export model=yolov3u.pt format=onnx``) or a Darknet-to-ONNX converter.

Pre-processing is ultralytics' letterbox: scale r = min(H/h, W/w), resize to
(round(w r), round(h r)) with bilinear interpolation, pad centrally with grey 114 (the left/top
pad is round(pad / 2 - 0.1)). Boxes are mapped back by (x - pad_x) / r, (y - pad_y) / r and
clipped to the frame [0, w] x [0, h]. Then the confidence threshold (score > conf), the class
filter on the best class (default COCO person = 0; ``classes=None`` keeps all) and class-aware
NMS (``cv2.dnn.NMSBoxes`` on boxes shifted per class id, so different classes never suppress
each other).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from depthnet.errors import InputError
from depthnet.follow.types import Detection

DEFAULT_SIDE = 640  # a dynamic input side (ultralytics' default image size)
PAD_VALUE = 114

#: the 80 COCO class names in the order of the YOLO class ids
COCO_NAMES = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant",
    "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)  # fmt: skip
LAYOUTS = ("v5", "v8")


class DetectorError(InputError, ValueError):
    """The detector model cannot be used (Darknet files, unknown output shape, bad input)."""


def letterbox(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize ``image`` (h, w, 3) into ``size`` = (H, W) keeping its aspect, padded with 114.

    Returns (the padded H x W x 3 image, the scale r, the (left, top) pad in pixels).
    """
    h, w = image.shape[:2]
    out_h, out_w = int(size[0]), int(size[1])
    r = min(out_h / h, out_w / w)
    new_w, new_h = int(round(w * r)), int(round(h * r))
    dw, dh = (out_w - new_w) / 2.0, (out_h - new_h) / 2.0
    left, top = int(round(dw - 0.1)), int(round(dh - 0.1))
    right, bottom = out_w - new_w - left, out_h - new_h - top
    if (new_w, new_h) != (w, h):
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    padded = cv2.copyMakeBorder(
        image, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(PAD_VALUE, PAD_VALUE, PAD_VALUE)
    )
    return padded, r, (float(left), float(top))


def output_layout(shape: Sequence[int], num_classes: int = len(COCO_NAMES)) -> tuple[str, int]:
    """("v5" | "v8", number of classes) of a YOLO output shape; DetectorError when neither fits."""
    shape = tuple(shape)
    if len(shape) != 3 or shape[0] != 1 or not all(isinstance(s, int) and s > 0 for s in shape):
        raise DetectorError(
            f"unknown YOLO output shape {shape}: expected (1, N, 5 + C) (YOLOv5) or (1, 4 + C, N) (YOLOv8)"
        )
    _, a, b = shape
    if b == 5 + num_classes and a != 4 + num_classes:
        return "v5", num_classes
    if a == 4 + num_classes and b != 5 + num_classes:
        return "v8", num_classes
    v8_ok, v5_ok = a >= 5, b >= 6
    if v8_ok and (a < b or not v5_ok):
        return "v8", a - 4
    if v5_ok:
        return "v5", b - 5
    raise DetectorError(
        f"unknown YOLO output shape {shape}: expected (1, N, 5 + C) (YOLOv5) or (1, 4 + C, N) (YOLOv8)"
    )


def decode(output: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes cx, cy, w, h as (N, 4), best score (N,), best class id (N,)) of a raw YOLO output."""
    out = np.asarray(output, dtype=np.float32)[0]
    if layout == "v8":
        out = out.T  # (N, 4 + C)
        cls = out[:, 4:]
        ids = cls.argmax(axis=1)
        scores = cls[np.arange(len(out)), ids]
    elif layout == "v5":
        cls = out[:, 5:]
        ids = cls.argmax(axis=1)
        scores = out[:, 4] * cls[np.arange(len(out)), ids]
    else:
        raise DetectorError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    return out[:, :4], scores, ids


DETECTOR_BACKENDS = ("onnxruntime", "openvino")


def _ort_session(path: Path, providers: Sequence[str] | None, threads: int | None):
    import onnxruntime as ort  # optional dependency of the package

    available = ort.get_available_providers()
    wanted = list(providers) if providers else ["CPUExecutionProvider"]
    missing = [p for p in wanted if p not in available]
    if missing:
        raise DetectorError(
            f"execution provider(s) {', '.join(missing)} not available in this onnxruntime build; "
            f"available: {', '.join(available)}"
        )
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    if threads:
        opts.intra_op_num_threads = int(threads)
    return ort.InferenceSession(str(path), sess_options=opts, providers=wanted)


class _OpenVinoSession:
    """The detector's ONNX file compiled by OpenVINO, called like an ORT session."""

    def __init__(self, path: Path, precision: str, threads: int | None) -> None:
        from depthnet.runtime.openvino_runtime import compile_config, shared_core  # the [openvino] extra

        core = shared_core()
        self.model = core.read_model(str(path))
        self.compiled = core.compile_model(self.model, "CPU", compile_config(precision, threads, core))

    def signature(self):
        """(input name, input shape, input type, output shape), dynamic sizes as None."""

        def dims(partial):
            return [d.get_length() if d.is_static else None for d in partial]

        inp, out = self.model.inputs[0], self.model.outputs[0]
        in_type = "tensor(float16)" if inp.get_element_type().get_type_name() == "f16" else "tensor(float)"
        return inp.get_any_name(), dims(inp.get_partial_shape()), in_type, dims(out.get_partial_shape())

    def run(self, _outputs, feeds: dict):
        (x,) = feeds.values()
        return [self.compiled([x])[self.compiled.outputs[0]]]


class YoloDetector:
    """Persons (or other COCO classes) in BGR frames from an ultralytics-format YOLO ONNX model.

    ``conf``: score threshold; ``iou``: NMS IoU threshold; ``classes``: class ids kept (None =
    all); ``providers``: ONNX Runtime execution providers (None = CPU); ``threads``: intra-op
    threads (None = ORT's default); ``names``: class names (default COCO); ``max_det``: most
    boxes per frame, highest scores first; ``backend``: ``onnxruntime`` or ``openvino`` (the
    same ONNX file compiled by OpenVINO's CPU plugin, ``precision`` fp32 or bf16).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        conf: float = 0.25,
        iou: float = 0.45,
        classes: Sequence[int] | None = (0,),
        providers: Sequence[str] | None = None,
        threads: int | None = None,
        names: Sequence[str] = COCO_NAMES,
        layout: str | None = None,
        max_det: int = 300,
        backend: str = "onnxruntime",
        precision: str = "fp32",
    ) -> None:
        path = Path(path)
        if path.suffix.lower() in (".cfg", ".weights"):
            raise DetectorError(
                f"{path}: Darknet .cfg/.weights models cannot be loaded (OpenCV 5 removed the Darknet "
                "importer); convert the model to ONNX first, e.g. ultralytics' YOLOv3u "
                "(`yolo export model=yolov3u.pt format=onnx`) or a Darknet-to-ONNX converter"
            )
        if not path.is_file():
            raise DetectorError(f"{path}: no such detector model file")
        if layout is not None and layout not in LAYOUTS:
            raise DetectorError(f"layout must be one of {LAYOUTS} or None, got {layout!r}")
        self.path, self.conf, self.iou, self.max_det = path, float(conf), float(iou), int(max_det)
        self.classes = None if classes is None else {int(c) for c in classes}
        self.names = tuple(names)

        if backend not in DETECTOR_BACKENDS:
            raise DetectorError(f"backend must be one of {DETECTOR_BACKENDS}, got {backend!r}")
        self.backend = backend
        try:
            if backend == "openvino":
                self.session = _OpenVinoSession(path, precision, threads)
                self.providers = [f"OpenVINO CPU {precision}"]
                in_name, in_shape, in_type, out_shape = self.session.signature()
            else:
                self.session = _ort_session(path, providers, threads)
                self.providers = self.session.get_providers()
                inp, out = self.session.get_inputs()[0], self.session.get_outputs()[0]
                in_name, in_shape, in_type, out_shape = inp.name, inp.shape, inp.type, out.shape
        except DetectorError:
            raise
        except Exception as e:  # not a model file (garbage, truncated, another format)
            reason = (str(e).strip().splitlines() or [type(e).__name__])[-1]
            raise DetectorError(f"{path}: cannot load as a YOLO {backend} model ({reason})") from None
        if len(in_shape) != 4 or (isinstance(in_shape[1], int) and in_shape[1] != 3):
            raise DetectorError(f"{path}: input {in_name!r} has shape {in_shape}, expected (1, 3, H, W)")
        if len(out_shape) != 3:  # e.g. a depth model (1, 1, H, W) given as the detector
            raise DetectorError(
                f"{path}: output shape {tuple(out_shape)} is not a YOLO output: expected (1, N, 5 + C) (YOLOv5) "
                "or (1, 4 + C, N) (YOLOv8)"
            )
        self.input_name = in_name
        self.input_dtype = np.float16 if in_type == "tensor(float16)" else np.float32
        self.size = tuple(s if isinstance(s, int) and s > 0 else DEFAULT_SIDE for s in in_shape[2:])
        static = all(isinstance(s, int) for s in out_shape)
        try:
            self.layout = layout if layout is not None else (output_layout(out_shape)[0] if static else None)
        except DetectorError as e:
            raise DetectorError(f"{path}: {e}") from None

    def preprocess(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, float, tuple[float, float]]:
        """(the (1, 3, H, W) input tensor, scale r, (left, top) pad) of a BGR frame."""
        img = np.asarray(frame_bgr)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        elif img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
            raise DetectorError(f"expected a BGR frame (h, w, 3), got shape {img.shape}")
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        padded, r, pad = letterbox(img, self.size)
        x = cv2.cvtColor(padded, cv2.COLOR_BGR2RGB).transpose(2, 0, 1)[None]
        return np.ascontiguousarray(x, dtype=self.input_dtype) / self.input_dtype(255.0), r, pad

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        """Detections (frame-pixel boxes, class name, score) of one BGR frame, best first."""
        x, r, (pad_x, pad_y) = self.preprocess(frame_bgr)
        output = self.session.run(None, {self.input_name: x})[0]  # both backends: ORT's call form
        if self.layout is None:  # dynamic output shape: recognised on the first frame
            self.layout = output_layout(output.shape)[0]
        return self.postprocess(output, self.layout, r, (pad_x, pad_y), frame_bgr.shape[:2])

    def postprocess(
        self,
        output: np.ndarray,
        layout: str,
        r: float,
        pad: tuple[float, float],
        frame_shape: tuple[int, int],
    ) -> list[Detection]:
        """Threshold, class filter, NMS and letterbox inversion of one raw output."""
        if output.ndim != 3 or output.shape[0] != 1:
            raise DetectorError(f"unknown YOLO output shape {tuple(output.shape)}")
        xywh, scores, ids = decode(output, layout)
        keep = np.isfinite(scores) & (scores > self.conf) & np.isfinite(xywh).all(axis=1)
        keep &= (xywh[:, 2] > 0) & (xywh[:, 3] > 0)
        if self.classes is not None:
            keep &= np.isin(ids, list(self.classes))
        xywh, scores, ids = xywh[keep], scores[keep], ids[keep]
        if not len(scores):
            return []
        # class-aware NMS in input pixels: each class shifted by its id times more than the input side
        xyxy = np.concatenate([xywh[:, :2] - xywh[:, 2:] / 2.0, xywh[:, :2] + xywh[:, 2:] / 2.0], axis=1)
        xyxy = xyxy.astype(np.float64)
        shift = (ids.astype(np.float64) * (max(self.size) + 1.0))[:, None]
        rects = [(a + s, b + s, c - a, d - b) for (a, b, c, d), s in zip(xyxy.tolist(), shift[:, 0].tolist())]
        picked = cv2.dnn.NMSBoxes(rects, scores.astype(np.float64).tolist(), self.conf, self.iou)
        order = sorted(np.asarray(picked, dtype=int).reshape(-1).tolist(), key=lambda i: -scores[i])
        h, w = int(frame_shape[0]), int(frame_shape[1])
        boxes = (xyxy - np.array([pad[0], pad[1], pad[0], pad[1]])) / r
        boxes = boxes.clip(0.0, np.array([w, h, w, h], dtype=np.float64))
        result = []
        for i in order[: self.max_det]:
            if boxes[i, 2] <= boxes[i, 0] or boxes[i, 3] <= boxes[i, 1]:
                continue  # nothing of it inside the frame
            cid = int(ids[i])
            label = self.names[cid] if 0 <= cid < len(self.names) else str(cid)
            result.append(Detection(tuple(float(v) for v in boxes[i]), label=label, score=float(scores[i])))
        return result

    __call__ = detect
