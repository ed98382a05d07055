"""The deployment frame contract and the host-side pre-processing of ONNX Runtime (numpy/cv2, torch-free).

A frame is one OpenCV BGR uint8 HxWx3 camera image. For a model without embedded
pre-processing the host computes what `depthnet.inference.network_input` computes in PyTorch:
BGR -> RGB, ``(x / 255 - mean) / std`` (the model's RGB statistics), and a bilinear resize to
the network size given by the one rule `depthnet.camera.fit_size` when the model cannot take
the frame's size; the depth comes back at the network size and is resized to the frame's.
"""

from __future__ import annotations

import glob
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from depthnet.camera import fit_size
from depthnet.errors import ModelInputError


def check_frame(frame_bgr) -> None:
    """The deployment input contract: one uint8 BGR HxWx3 frame (else `ModelInputError`)."""
    if (
        not isinstance(frame_bgr, np.ndarray)
        or frame_bgr.ndim != 3
        or frame_bgr.shape[2] != 3
        or frame_bgr.size == 0
    ):
        raise ModelInputError(
            f"expected a BGR HxWx3 frame, got {getattr(frame_bgr, 'shape', type(frame_bgr))}"
        )
    if frame_bgr.dtype != np.uint8:
        raise ModelInputError(f"expected a uint8 frame, got {frame_bgr.dtype}")


def network_size(
    height: int,
    width: int,
    multiple: int,
    *,
    resize_in_graph: bool = False,
    static_size: tuple[int, int] | None = None,
) -> tuple[int, int]:
    """The (H, W) an ONNX graph is fed for an HxW frame.

    A static graph input takes only its own size. A graph that resizes inside rounds each side
    to the nearest multiple, which is 0 for sides <= multiple / 2: such frames are resized on the
    host first, by `fit_size`. Otherwise sides that are multiples pass as they are and the
    others get `fit_size`.
    """
    if static_size is not None:
        return static_size
    if resize_in_graph:
        return (height, width) if min(height, width) > multiple // 2 else fit_size(height, width, multiple)
    if height % multiple == 0 and width % multiple == 0:
        return height, width
    return fit_size(height, width, multiple)


class ExportedModelSizing:
    """``model_size`` of the runtimes of an exported model (ONNX Runtime, OpenVINO): they set
    ``meta`` (its `DeployMetadata`) and ``static_size`` (None for free spatial axes)."""

    meta: Any
    static_size: tuple[int, int] | None

    def model_size(self, height: int, width: int) -> tuple[int, int]:
        """The (H, W) the graph will be fed for an HxW frame (`network_size`)."""
        return network_size(
            height,
            width,
            self.meta.size_multiple,
            resize_in_graph=self.meta.resize_in_graph,
            static_size=self.static_size,
        )

    def graph_input(self, frame_bgr: np.ndarray) -> np.ndarray:
        """The input of the whole graph for one frame, what a quantiser calibrates on: `prepare`'s,
        except that a frame-input model (embedded pre-processing) gets the uint8 frame resized to
        the size it is fed at, where `prepare` would give its network part a float input."""
        if not self.meta.embedded_preprocessing:
            return self.prepare(frame_bgr)[0]
        check_frame(frame_bgr)
        return np.ascontiguousarray(resize_bilinear(frame_bgr, self.model_size(*frame_bgr.shape[:2])))


def bgr_affine(mean: Sequence[float], std: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel float32 scale 1 / (255 std) and offset -mean / std in BGR order, from RGB statistics."""
    m = np.asarray(mean, dtype=np.float64)[::-1]
    s = np.asarray(std, dtype=np.float64)[::-1]
    return (1.0 / (255.0 * s)).astype(np.float32), (-m / s).astype(np.float32)


def resize_bilinear(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """cv2 bilinear resize to (H, W) (half-pixel centres, like ``align_corners=False``); a no-op at the same size."""
    if tuple(image.shape[:2]) == tuple(size):
        return image
    return cv2.resize(image, (int(size[1]), int(size[0])), interpolation=cv2.INTER_LINEAR)


def normalized_nchw(
    frame_bgr: np.ndarray, affine: tuple[np.ndarray, np.ndarray], size: tuple[int, int]
) -> np.ndarray:
    """The float32 ``(1, 3, H', W')`` RGB network input of one BGR uint8 frame.

    ``(v / 255 - mean) / std`` as one multiply-add per BGR channel, then the bilinear resize to
    `size`, then BGR HWC -> RGB NCHW.
    """
    scale, offset = affine
    x = frame_bgr.astype(np.float32)
    x *= scale
    x += offset
    x = resize_bilinear(x, size)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[::-1][None])


#: how close a network part's depth must be to its whole graph's on `ramp_frame`
#: (`network_part_agrees`): float graphs to float rounding (metres); int8 graphs, whose
#: roundings flip under input changes of 1e-6 (0.2-0.5 % abs rel between the two inputs), to a
#: mean relative difference a wrong cut (e.g. the channels swapped: 18 %) is far above
NETWORK_PART_ATOL = 1e-4
NETWORK_PART_INT8_RTOL = 0.02


def network_part_agrees(whole: np.ndarray, cut: np.ndarray, file_precision: str) -> bool:
    """Whether a frame-input graph's network part computes what the whole graph computes, from
    their depths on `ramp_frame` (see `NETWORK_PART_ATOL`); `file_precision` is the model
    file's (fp32, or an int8 variant's ``int8_*``)."""
    if whole.shape != cut.shape:
        return False
    diff = np.abs(whole.astype(np.float64) - cut)
    if str(file_precision).startswith("int8"):
        return bool(np.mean(diff) <= NETWORK_PART_INT8_RTOL * np.mean(np.abs(whole)))
    return bool(np.max(diff) <= NETWORK_PART_ATOL)


#: logged (path, reason) when a frame-input model's network part cannot be run alone
UINT8_RESIZE_WARNING = (
    "%s: %s; frames of sizes this frame-input graph cannot take are resized as uint8 on the host, which "
    "re-quantises them (centimetres from the PyTorch path). Export with resize_to_multiple=true to resize "
    "inside the graph."
)


def ramp_frame(size: tuple[int, int]) -> np.ndarray:
    """A deterministic BGR uint8 frame of every level, which a runtime feeds a frame-input graph
    and its network part (`depthnet.runtime.onnx_runtime.network_part`) to check that the cut
    computes what the whole graph computes."""
    ramp = np.add.outer(np.arange(size[0]), 3 * np.arange(size[1])) % 256
    return np.ascontiguousarray(np.stack([ramp, ramp[::-1], 255 - ramp], -1).astype(np.uint8))


def depth_at(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """An HxW depth map resized bilinearly back to the frame's (H, W)."""
    return resize_bilinear(depth, size)


#: image file suffixes read as images (by OpenCV) by the folder source and `depthnet predict`
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
#: video file suffixes read frame by frame (by OpenCV) by `depthnet predict` and `depthnet quantize --images`
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")


def _is_media(path: Path) -> bool:
    """Whether ``path`` has an image or a video suffix (`IMAGE_EXTENSIONS`, `VIDEO_EXTENSIONS`)."""
    return path.suffix.lower() in IMAGE_EXTENSIONS + VIDEO_EXTENSIONS


def media_files(spec: str | Path) -> tuple[list[tuple[Path, Path]], str | None]:
    """The files one input spec names, sorted: a file; a folder, searched recursively for image
    and video files; or a glob (``*``, ``?``, ``[``; ``**`` recursive), every file it matches.
    Each file comes with its path relative to the spec's root (the folder, or the glob's leading
    folders without a wildcard; a file's own name). The second item is the reason a spec gives
    no file (``"<spec>: no such file or folder"``), else None."""
    path = Path(spec)
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file() and _is_media(p))
        if not files:
            return [], f"{spec}: no image or video files ({', '.join(IMAGE_EXTENSIONS + VIDEO_EXTENSIONS)})"
        return [(p, p.relative_to(path)) for p in files], None
    if path.is_file():
        return [(path, Path(path.name))], None
    if _GLOB_MAGIC & set(str(spec)):
        root = _glob_root(str(spec))
        files = sorted(Path(p) for p in glob.glob(str(spec), recursive=True) if Path(p).is_file())
        if not files:
            return [], f"{spec}: no file matches"
        return [(p, p.relative_to(root)) for p in files], None
    return [], f"{spec}: no such file or folder"


_GLOB_MAGIC = set("*?[")


def _glob_root(pattern: str) -> Path:
    """The leading folders of a glob pattern that hold no wildcard."""
    fixed = []
    for part in Path(pattern).parts[:-1]:
        if _GLOB_MAGIC & set(part):
            break
        fixed.append(part)
    return Path(*fixed) if fixed else Path(".")


#: the smallest height and width of a frame (`as_bgr`)
MIN_FRAME_SIDE = 2


def as_bgr(image) -> tuple[np.ndarray | None, str | None]:
    """Normalise a decoded frame to BGR uint8 HxWx3: grey -> BGR, BGRA -> BGR, 16-bit -> 8-bit.
    Returns (None, reason) for empty or unusable frames."""
    if image is None:
        return None, "unreadable"
    if not isinstance(image, np.ndarray) or image.size == 0 or image.ndim not in (2, 3):
        return None, "empty"
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        return None, f"unsupported dtype {image.dtype}"
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    elif image.shape[2] == 1:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] != 3:
        return None, f"{image.shape[2]} channels"
    if min(image.shape[:2]) < MIN_FRAME_SIDE:
        h, w = image.shape[:2]
        return None, f"{h}x{w} pixels, smaller than the minimum {MIN_FRAME_SIDE}x{MIN_FRAME_SIDE}"
    return np.ascontiguousarray(image), None
