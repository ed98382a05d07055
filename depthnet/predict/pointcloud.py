"""Depth maps to coloured point clouds and binary PLY files (numpy only, torch-free).

Conventions of `depthnet.camera`: pixel centres at integer (u, v), camera x right, y down,
z forward; a depth map holds Z in metres, so a pixel (u, v) of depth Z is the point
X = (u - cx) Z / fx, Y = (v - cy) Z / fy, Z. A pixel is invalid (no point) when its depth is
non-finite, <= 0 or beyond ``max_depth``.

The file is PLY 1.0 (Turk, "The PLY Polygon File Format", 1994), ``binary_little_endian``,
one ``vertex`` element with float ``x y z`` and uchar ``red green blue``, the layout
Open3D, MeshLab and CloudCompare read.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from depthnet.camera import intrinsics, pinhole

__all__ = ["PLY_DTYPE", "backproject", "camera_matrix", "read_ply", "write_ply"]

PLY_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)


def camera_matrix(
    height: int,
    width: int,
    *,
    intrinsics_px: Sequence[float] | None = None,
    hfov_deg: float | None = None,
) -> np.ndarray:
    """3x3 K for HxW frames: ``intrinsics_px`` (fx, fy, cx, cy in pixels of these frames), or a
    horizontal field of view (fx = fy = W / (2 tan(hfov / 2)), centred principal point), or by
    default `depthnet.camera.intrinsics` (NYU Depth V2's focal scaled to the frame)."""
    if intrinsics_px is not None and hfov_deg is not None:
        raise ValueError("give the intrinsics or the horizontal field of view, not both")
    if intrinsics_px is not None:
        fx, fy, cx, cy = (float(v) for v in intrinsics_px)
        if not (fx > 0 and fy > 0):
            raise ValueError(f"focal lengths must be > 0, got fx={fx}, fy={fy}")
        return pinhole(fx, fy, cx, cy)
    if hfov_deg is not None:
        if not 0 < float(hfov_deg) < 180:
            raise ValueError(f"the horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
        f = width / (2.0 * math.tan(math.radians(float(hfov_deg)) / 2.0))
        return pinhole(f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    return intrinsics(height, width)


def backproject(
    depth: np.ndarray, K: np.ndarray, *, max_depth: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 camera-frame points of the valid pixels of an HxW depth map, and the HxW
    validity mask (row-major order: the i-th point is the i-th True pixel)."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"expected an HxW depth map, got shape {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    if max_depth is not None:
        valid &= d <= float(max_depth)
    v, u = np.nonzero(valid)
    z = d[v, u]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    points = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1).astype(np.float32)
    return points, valid


def write_ply(path: str | os.PathLike, points: np.ndarray, colors_rgb: np.ndarray | None = None) -> int:
    """Write (N, 3) points with optional (N, 3) uint8 RGB colours (grey 255 without) as binary PLY;
    returns N."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(points)
    vertices = np.empty(n, dtype=PLY_DTYPE)
    vertices["x"], vertices["y"], vertices["z"] = points[:, 0], points[:, 1], points[:, 2]
    colors = np.full((n, 3), 255, np.uint8) if colors_rgb is None else np.asarray(colors_rgb, np.uint8)
    if colors.shape != (n, 3):
        raise ValueError(f"expected ({n}, 3) colours, got {colors.shape}")
    vertices["red"], vertices["green"], vertices["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment depthnet point cloud, metres, camera frame "
        f"(x right, y down, z forward)\nelement vertex {n}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path = Path(path)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(vertices.tobytes())
    return n


def read_ply(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """The header lines and the vertex records of a PLY file written by `write_ply`."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    header = data[: end + len(b"end_header")].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: not a binary little-endian PLY file")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    body = data[end + len(b"end_header\n") :]
    return header, np.frombuffer(body, dtype=PLY_DTYPE, count=count)
