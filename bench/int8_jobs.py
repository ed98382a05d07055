"""The deploy bench's int8 quantisations, each in a child process, run in the background.

Both quantisers spend most of their time in single-threaded graph passes (NNCF: pattern
matching, SmoothQuant, the compile of its statistics model; ONNX Runtime: the calibration
graph's augmentation and the QDQ insertion), not in the calibration frames: on MiT-B4 at
480x640 each takes about a minute with two frames. Run two at a time while the float paths
are built, they finish in about the time of the slower one. Nothing is timed while they run:
the bench builds every path first, then measures its floors and times the paths.

A child process also gives its memory back to the OS when it ends (the calibration passes
hold gigabytes at 480x640).
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

_NNCF_CHILD = """
import sys
import time
import nncf, numpy as np, openvino as ov
from depthnet.export.nncf_quant import nncf_options
onnx, h, w, npy, xml = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
m = ov.Core().read_model(onnx)
m.reshape({m.input(0): ov.PartialShape([1, 3, h, w])})
calib = list(np.load(npy))
q = nncf.quantize(m, nncf.Dataset(calib), **nncf_options(m, len(calib)))
ov.save_model(q, xml)
"""

_ORT_CHILD = """
import sys
import time
import numpy as np
from depthnet.export.variants import quantize_int8
src, dst, npy, ops = sys.argv[1:5]
quantize_int8(src, dst, mode="static", calibration_inputs=list(np.load(npy)), op_types=ops.split(",") if ops else None)
"""

KINDS = {"nncf": "OpenVINO NNCF int8", "ort_static": "ONNX Runtime static QDQ int8"}


def variant_file(onnx_path: Path, kind: str, network_size: tuple[int, int]) -> Path:
    """Where a quantised model goes: next to the fp32 ONNX file, one per network size."""
    h, w = network_size
    suffix = ".xml" if kind == "nncf" else ".onnx"
    return onnx_path.with_name(f"{onnx_path.stem}.{kind}_int8_{h}x{w}{suffix}")


def _quantise(kind: str, onnx_path: Path, network_size, inputs: np.ndarray, ops: str) -> tuple[Path, float]:
    t0 = time.perf_counter()
    dst = variant_file(onnx_path, kind, network_size)
    npy = dst.with_name(dst.stem + ".calib.npy")
    np.save(npy, inputs)
    if kind == "nncf":
        argv = [_NNCF_CHILD, str(onnx_path), str(network_size[0]), str(network_size[1]), str(npy), str(dst)]
    else:
        argv = [_ORT_CHILD, str(onnx_path), str(dst), str(npy), ops]
    try:
        subprocess.run([sys.executable, "-c", *argv], check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as e:
        last = (e.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{KINDS[kind]} quantisation failed: {last}") from None
    finally:
        npy.unlink(missing_ok=True)
    return dst, time.perf_counter() - t0


class Quantiser:
    """Quantisation jobs keyed by (ONNX file, network size, kind), at most ``jobs`` at once."""

    def __init__(self, jobs: int = 2):
        self._pool = ThreadPoolExecutor(max_workers=max(1, int(jobs)), thread_name_prefix="int8")
        self._jobs: dict[tuple[str, tuple[int, int], str], Future] = {}

    def submit(
        self,
        kind: str,
        onnx_path: Path,
        network_size: tuple[int, int],
        inputs: Sequence[np.ndarray],
        ops: Sequence[str] | None = None,
    ) -> None:
        """Start (or queue) one quantisation on prepared network inputs (NCHW float32)."""
        if kind not in KINDS:
            raise ValueError(f"unknown int8 kind {kind!r}; expected one of {list(KINDS)}")
        key = (str(onnx_path), tuple(network_size), kind)
        if key not in self._jobs:
            stacked = np.stack([np.asarray(x, np.float32) for x in inputs])
            self._jobs[key] = self._pool.submit(
                _quantise, kind, Path(onnx_path), tuple(network_size), stacked, ",".join(ops or ())
            )

    def result(self, kind: str, onnx_path: Path, network_size: tuple[int, int]) -> tuple[Path, float]:
        """The quantised model's path and the seconds its child took, once its job ends (its
        error is raised here)."""
        return self._jobs[(str(onnx_path), tuple(network_size), kind)].result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
