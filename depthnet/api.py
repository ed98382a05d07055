"""Depth for your own images: ``depthnet.load(path)`` and one estimator for every backend.

    import depthnet
    est = depthnet.load("model.onnx")          # or a checkpoint (.pt), or a saved model folder
    depth = est.predict("photo.jpg")           # HxW float32 metres at the photo's size

`load` takes a depthnet checkpoint (PyTorch), an exported ONNX file (ONNX Runtime) or a saved
model folder (``depthnet.from_pretrained``), and returns a `DepthEstimator` whose `predict`
takes an image path, a numpy array (``color="bgr"`` as OpenCV reads, or ``"rgb"``) or a PIL
image of any size. The network runs at `depthnet.camera.fit_size` of the image; every backend
follows the one rule of `depthnet.inference.network_input` (normalise, then resize the float
input bilinearly, half-pixel centres; the depth resized back the same way), so PyTorch and ONNX
agree to float rounding at any size. Like Depth-Anything-V2's ``infer_image`` and transformers'
``pipeline("depth-estimation")``, the result is the network's own depth: the linear correction
D_c = c_o + c_s * D (the network's paper, eq. 3) corrects read-out distances, not maps, and
the backends return the raw depth (an ONNX graph that applies it has it undone).

Torch-free for ONNX models: torch is imported only when a checkpoint or a folder is loaded.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from depthnet.errors import InputError
from depthnet.runtime.frames import IMAGE_EXTENSIONS, as_bgr, depth_at

__all__ = ["COLORS", "IMAGE_EXTENSIONS", "DepthEstimator", "ImageError", "load", "read_image", "to_bgr"]

COLORS = ("bgr", "rgb")


class ImageError(InputError, ValueError):
    """An input that is not a readable image (missing or corrupt file, wrong array)."""


def read_image(path: str | os.PathLike) -> np.ndarray:
    """An image file as BGR uint8 HxWx3 (grey, BGRA and 16-bit files converted); `ImageError` otherwise."""
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)  # imdecode: any file name, on every platform
    except OSError as e:
        raise ImageError(f"{path}: cannot read ({e.strerror or e})") from e
    try:
        raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    except cv2.error:
        raw = None
    image, reason = as_bgr(raw)
    if image is None:
        raise ImageError(f"{path}: not a readable image ({reason})")
    return image


def to_bgr(image: Any, color: str = "bgr") -> np.ndarray:
    """A path, a numpy array (uint8 HxW, HxWx3 or HxWx4 in `color` order) or a PIL image -> BGR uint8 HxWx3.

    Files and PIL images carry their own channel order; `color` applies to arrays only.
    """
    if color not in COLORS:
        raise ValueError(f"color must be one of {COLORS}, got {color!r}")
    if isinstance(image, (str, os.PathLike)):
        return read_image(image)
    if type(image).__module__.startswith("PIL.") and hasattr(image, "convert"):
        return np.ascontiguousarray(np.asarray(image.convert("RGB"))[:, :, ::-1])
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(image, torch.Tensor):
        raise ImageError("pass images as numpy arrays (HxWx3 uint8), paths or PIL images, not tensors")
    if not isinstance(image, np.ndarray):
        raise ImageError(f"expected an image path, a numpy array or a PIL image, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(
            f"expected a uint8 image (0..255), got {image.dtype}; e.g. (img * 255).round().astype(np.uint8)"
        )
    if image.ndim == 3 and image.shape[2] in (3, 4) and color == "rgb":
        image = image[:, :, [2, 1, 0, 3][: image.shape[2]]]
    bgr, reason = as_bgr(np.ascontiguousarray(image))
    if bgr is None:
        raise ImageError(f"not an image: {reason} (shape {image.shape})")
    return bgr


class DepthEstimator:
    """Metric depth for images of any size, on whichever backend `load` picked.

    ``backend``: an `OnnxDepthModel`, `OpenVinoDepthModel` or `TorchDepthModel` (``predict(frame_bgr)``,
    ``predict_batch(frames)``, ``meta``). ``flip_tta``: average with the prediction on the
    mirrored image (the test-time augmentation of BTS and AdaBins), the default of every call.
    ``max_side``: images whose longer side exceeds it are first shrunk (``cv2.INTER_AREA``) so
    the network runs at most at that size (a 12-megapixel photo at full size needs tens of GB);
    the depth comes back at the image's size either way. None: the image's own size.
    """

    def __init__(self, backend, *, flip_tta: bool = False, max_side: int | None = None) -> None:
        if max_side is not None and int(max_side) < 32:
            raise ValueError(f"max_side must be >= 32, got {max_side}")
        self.backend = backend
        self.flip_tta = bool(flip_tta)
        self.max_side = None if max_side is None else int(max_side)
        self.choice = None  # how `load` chose the backend and precision (`depthnet.runtime.auto.Resolved`)

    @property
    def meta(self):
        """The model's `depthnet.runtime.contract.DeployMetadata` (name, encoder, max_depth, ...)."""
        return self.backend.meta

    @property
    def max_depth(self) -> float:
        """The largest depth the network can output (metres)."""
        return float(self.backend.meta.max_depth)

    @property
    def path(self) -> Path:
        return self.backend.path

    @property
    def providers(self) -> list[str]:
        return list(self.backend.providers)

    def __repr__(self) -> str:
        return (
            f"DepthEstimator({self.meta.model_name}, {self.path}, {', '.join(self.providers)}, "
            f"flip_tta={self.flip_tta})"
        )

    def __call__(self, image, **kwargs) -> np.ndarray:
        return self.predict(image, **kwargs)

    def predict(self, image, *, color: str = "bgr", flip_tta: bool | None = None) -> np.ndarray:
        """HxW float32 depth in metres at the image's size (see `to_bgr` for what `image` may be)."""
        return self.predict_batch([image], color=color, flip_tta=flip_tta)[0]

    def predict_batch(
        self,
        images: Iterable,
        *,
        color: str = "bgr",
        flip_tta: bool | None = None,
        batch_size: int = 8,
    ) -> list[np.ndarray]:
        """`predict` for each image; images of one size share a network batch (``batch_size``
        images, mirrored copies included in the count of the backend's batch)."""
        frames = [to_bgr(im, color) for im in images]
        tta = self.flip_tta if flip_tta is None else bool(flip_tta)
        out: list[np.ndarray] = []
        for start in range(0, len(frames), max(1, int(batch_size))):
            chunk = frames[start : start + max(1, int(batch_size))]
            sizes = [f.shape[:2] for f in chunk]
            shrunk = [self._shrink(f) for f in chunk]
            if tta:
                mirrored = [np.ascontiguousarray(f[:, ::-1]) for f in shrunk]
                depths = self.backend.predict_batch(shrunk + mirrored)
                n = len(shrunk)
                depths = [0.5 * (d + m[:, ::-1]) for d, m in zip(depths[:n], depths[n:])]
            else:
                depths = self.backend.predict_batch(shrunk)
            out.extend(self._finish(d, s) for d, s in zip(depths, sizes))
        return out

    def _shrink(self, frame: np.ndarray) -> np.ndarray:
        h, w = frame.shape[:2]
        if self.max_side is None or max(h, w) <= self.max_side:
            return frame
        scale = self.max_side / max(h, w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        return cv2.resize(frame, size, interpolation=cv2.INTER_AREA)

    def _finish(self, depth: np.ndarray, size) -> np.ndarray:
        depth = depth_at(np.asarray(depth, dtype=np.float32), tuple(size))  # a no-op without max_side
        return np.ascontiguousarray(depth, dtype=np.float32)


def load(
    model,
    device: str = "cpu",
    precision: str | None = "auto",
    *,
    flip_tta: bool = False,
    max_side: int | None = None,
    threads: int | None = None,
    backend: str | None = "auto",
) -> DepthEstimator:
    """A `DepthEstimator` for a checkpoint, an ONNX file, a saved model folder or a network.

    Args:
        model: a ``.onnx`` file (ONNX Runtime), an OpenVINO IR ``.xml`` (e.g. an NNCF int8
            variant), a saved model folder (``config.json`` + ``model.safetensors``, read by
            ``depthnet.from_pretrained``), any other file as a depthnet checkpoint (PyTorch), or
            a depthnet ``nn.Module``.
        device: ``cpu`` | ``cuda`` | ``cuda:N`` (PyTorch, ONNX Runtime's CUDA provider) |
            ``tensorrt`` (ONNX Runtime).
        precision: ``auto`` (on the CPU: bf16 where the CPU runs it natively, AMX-BF16 or
            AVX512-BF16; a measured int8 variant where one is beside an ONNX model; else fp32);
            PyTorch and OpenVINO: fp32 | bf16; ONNX Runtime: fp32 (the file itself) or an
            exported variant (fp16, int8_dynamic, int8_static: ``<stem>.<precision>.onnx`` next
            to it). An explicit precision this CPU only emulates warns once, naming the feature
            it lacks.
        flip_tta: average with the prediction on the mirrored image (`DepthEstimator`).
        max_side: shrink images whose longer side exceeds it first (`DepthEstimator`).
        threads: CPU threads of the backend (None: its default).
        backend: ``auto`` (for an exported model OpenVINO where installed, else ONNX Runtime;
            PyTorch for a checkpoint), None (by the file: ``.onnx`` ONNX Runtime, ``.xml``
            OpenVINO, else PyTorch), ``onnxruntime``, ``openvino`` (the ``[openvino]`` extra,
            compiled with a dynamic shape: every image runs at its own size) or ``torch``.

    Returns:
        The estimator; ``estimator.choice`` says how ``auto`` chose (`depthnet.runtime.auto`;
        ``depthnet info`` prints the choice for this CPU; None when nothing was ``auto``). On a
        GPU device ``auto`` is fp32 on the file's runtime.

    Raises:
        ValueError naming the model for a backend, device or precision that cannot run it;
        FileNotFoundError for a missing model or variant.

    The one loader behind it is `depthnet.runtime.loader.open_model`, which the ground station,
    the simulator and the benchmarks call.
    """
    from depthnet.runtime.loader import open_model

    backend_model = open_model(
        model,
        device=device,
        backend=backend,
        precision=precision,
        threads=threads,
        shape="dynamic",  # every image at its own size
        size=None,
        where="depthnet.load",
    )
    est = DepthEstimator(backend_model, flip_tta=flip_tta, max_side=max_side)
    est.choice = backend_model.choice
    return est
