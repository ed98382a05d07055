"""File reading and writing shared by every dataset, with errors that name the file.

Conventions (see docs/data.md):

- RGB is read as uint8 HxWx3 in RGB order (OpenCV reads BGR; we convert).
- Depth PNGs are read unchanged (uint16 or uint8) and converted to float32 metres by the caller
  with an explicit scale, because each NYU layout stores depth differently.
- Depth PNGs are written by `write_depth_png` only: uint16 millimetres by
  `depthnet.camera.depth_to_mm_uint16` (the NYU / BTS encoding), so prepared ground truth and
  saved predictions of the same depth are the same bytes.
- ``.npy`` depth files hold float depth in metres, HxW (or 1xHxW / HxWx1).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch

from depthnet.camera import depth_to_mm_uint16
from depthnet.errors import InputError
from depthnet.files import write_atomic

cv2.setNumThreads(0)  # DataLoader workers provide the parallelism; keep OpenCV single-threaded


class DataError(InputError, RuntimeError):
    """A data file is missing, unreadable or inconsistent. The message names the file(s)."""


def where(list_file: str | os.PathLike | None, line: int | None) -> str:
    """Human-readable origin of a sample: ``' (listed in nyu_train.txt line 12)'``."""
    if list_file is None:
        return ""
    if line is None:
        return f" (listed in {list_file})"
    return f" (listed in {list_file} line {line})"


def read_rgb(path: str | os.PathLike, origin: str = "") -> np.ndarray:
    """Read an 8-bit colour image as uint8 HxWx3 RGB. Grey images are expanded to 3 channels."""
    path = str(path)
    if not os.path.isfile(path):
        raise DataError(f"RGB file not found: {path}{origin}")
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"cannot decode RGB file: {path}{origin}")
    if img.dtype != np.uint8:
        raise DataError(f"RGB file is not 8-bit ({img.dtype}): {path}{origin}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_depth_raw(path: str | os.PathLike, origin: str = "") -> np.ndarray:
    """Read a depth file without any scaling: uint16/uint8 HxW for PNG, float32 HxW for .npy."""
    path = str(path)
    if not os.path.isfile(path):
        raise DataError(f"depth file not found: {path}{origin}")
    if path.endswith(".npy"):
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as exc:  # ValueError, OSError, EOFError, ...
            raise DataError(f"cannot read depth .npy file: {path}{origin}: {exc}") from exc
        arr = np.squeeze(np.asarray(arr))
        if arr.ndim != 2:
            raise DataError(f"depth .npy file is not HxW (shape {arr.shape}): {path}{origin}")
        return arr.astype(np.float32, copy=False)
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"cannot decode depth file: {path}{origin}")
    if img.ndim == 3:
        # Some tools save grey depth as 3 identical channels; accept it, reject real colour.
        if not (np.array_equal(img[:, :, 0], img[:, :, 1]) and np.array_equal(img[:, :, 0], img[:, :, 2])):
            raise DataError(f"depth file has colour channels, expected one channel: {path}{origin}")
        img = img[:, :, 0]
    return img


def write_image_atomic(path: str | os.PathLike, img: np.ndarray, params: list[int] | None = None) -> None:
    """Write with OpenCV via a temporary file + rename, so an existing file is always complete.

    ``img`` is RGB (HxWx3) or single-channel; RGB is converted to OpenCV's BGR here.
    """
    path = Path(path)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)

    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), img, params or []):
            raise DataError(f"cannot write image: {path}")

    write_atomic(path, write, suffix=path.suffix, fsync=False)


def write_depth_png(path: str | os.PathLike, depth_m: np.ndarray) -> None:
    """Depth in metres -> uint16 millimetre PNG (`depthnet.camera.depth_to_mm_uint16`: round half
    to even, 0 = invalid), written atomically (`write_image_atomic`)."""
    write_image_atomic(path, depth_to_mm_uint16(depth_m))


def check_same_size(rgb: np.ndarray, depth: np.ndarray, rgb_path, depth_path, origin: str = "") -> None:
    if rgb.shape[:2] != depth.shape[:2]:
        raise DataError(
            f"RGB/depth size mismatch: {rgb_path} is {rgb.shape[1]}x{rgb.shape[0]} but "
            f"{depth_path} is {depth.shape[1]}x{depth.shape[0]} (WxH){origin}"
        )


def to_sample(rgb: np.ndarray, depth_m: np.ndarray, focal: float, name: str) -> dict:
    """Build the sample dict every dataset returns (see depthnet.data docstring)."""
    image = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0)
    depth = torch.from_numpy(np.ascontiguousarray(depth_m, dtype=np.float32))[None]
    depth = torch.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0).clamp_(min=0.0)
    return {"image": image, "depth": depth, "focal": float(focal), "name": name}
