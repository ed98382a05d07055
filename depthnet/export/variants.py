"""Reduced-precision ONNX variants (fp16, int8 dynamic / static) and their error against fp32 (torch-free).

The names are the ONNX variants of `depthnet.precision` (``names("onnx_variant")``); each
variant is written next to the fp32 model (``model.fp16.onnx`` ...) with the fp32 model's
metadata and its own ``precision``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from depthnet.precision import get_precision, names
from depthnet.runtime.contract import DeployMetadata, file_sha256, props_of, read_metadata, write_metadata
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.synthetic import frame_seed, render_scene


def check_precisions(requested: Iterable[str] | str | None) -> list[str]:
    """The reduced-precision variants asked for, by canonical name, fp32 (the exported model) dropped.

    `requested`: a list, or one name (``precisions=fp16`` on the command line) or a
    comma-separated string of names. ValueError naming the unknown ones and the valid choices
    (fp32 and the ONNX variants).
    """
    valid = ["fp32", *names("onnx_variant")]
    if requested is None:
        requested = []
    elif isinstance(requested, str):  # one value, not its characters
        requested = [part.strip() for part in requested.split(",") if part.strip()]
    canonical, unknown = [], []
    for name in requested:
        try:
            p = get_precision(name).name
        except ValueError:
            p = None
        if p not in valid:
            unknown.append(name)
        elif p != "fp32" and p not in canonical:
            canonical.append(p)
    if unknown:
        raise ValueError(f"precisions: unknown {unknown}, expected some of {valid}")
    return canonical


def depth_error(reference: np.ndarray, test: np.ndarray) -> dict[str, float]:
    """Error of a reduced-precision depth map against the fp32 one.

    Over the pixels where the fp32 depth is finite and > 0: ``abs_rel`` = mean |d - d32| / d32,
    ``delta_1.25`` = share of pixels with max(d/d32, d32/d) < 1.25, ``max_abs`` and
    ``mean_abs`` (metres); ``nonfinite`` counts non-finite pixels of the test map (as failures).
    """
    ref = np.asarray(reference, dtype=np.float64)
    out = np.asarray(test, dtype=np.float64)
    if ref.shape != out.shape:
        raise ValueError(f"shape mismatch {out.shape} vs fp32 {ref.shape}")
    valid = np.isfinite(ref) & (ref > 0)
    finite = np.isfinite(out)
    r, o = ref[valid & finite], out[valid & finite]
    nonfinite = int(np.sum(valid & ~finite))
    if r.size == 0:
        return {
            "abs_rel": math.nan,
            "delta_1.25": 0.0,
            "max_abs": math.nan,
            "mean_abs": math.nan,
            "nonfinite": nonfinite,
        }
    ratio = np.maximum(o / r, r / np.maximum(o, 1e-12))
    ratio[o <= 0] = np.inf
    n = r.size + nonfinite
    return {
        "abs_rel": float(np.mean(np.abs(o - r) / r)),
        "delta_1.25": float(np.sum(ratio < 1.25) / n),
        "max_abs": float(np.max(np.abs(o - r))),
        "mean_abs": float(np.mean(np.abs(o - r))),
        "nonfinite": nonfinite,
    }


def merge_errors(errors: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Frame-mean of abs_rel / delta / mean_abs, max of max_abs, sum of nonfinite."""
    if not errors:
        return {}
    return {
        "abs_rel": float(np.mean([e["abs_rel"] for e in errors])),
        "delta_1.25": float(np.mean([e["delta_1.25"] for e in errors])),
        "max_abs": float(np.max([e["max_abs"] for e in errors])),
        "mean_abs": float(np.mean([e["mean_abs"] for e in errors])),
        "nonfinite": int(sum(e["nonfinite"] for e in errors)),
    }


def sample_frames(
    n: int, height: int, width: int, seed: int = 0, split: str = "val", dataset=None
) -> list[np.ndarray]:
    """``n`` BGR uint8 HxW frames for calibration / error measurement.

    From ``dataset`` (a depthnet dataset: ``image`` 3xHxW RGB in [0, 1]; items evenly spaced
    over it) when given, else the procedural rooms of `depthnet.data.synthetic` rendered at
    HxW (nothing to download). Dataset frames are resized to HxW.
    """
    frames = []
    if dataset is not None:
        if len(dataset) == 0:
            raise ValueError("the dataset for calibration/evaluation frames is empty")
        for i in np.unique(np.linspace(0, len(dataset) - 1, max(1, n)).round().astype(int))[:n]:
            img = dataset[int(i)]["image"]
            img = img.numpy() if hasattr(img, "numpy") else np.asarray(img)
            rgb = np.clip(np.round(np.transpose(img, (1, 2, 0)) * 255.0), 0, 255).astype(np.uint8)
            if rgb.shape[:2] != (height, width):
                rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
            frames.append(np.ascontiguousarray(rgb[:, :, ::-1]))
        return frames
    # the renderer's module defines a torch Dataset: imported only when synthetic frames are asked for

    for i in range(n):
        rgb, _, _ = render_scene(frame_seed(seed, split, i), height, width)
        frames.append(np.ascontiguousarray(rgb[:, :, ::-1]))
    return frames


def image_files(specs: Sequence[str | Path]) -> list[Path]:
    """The image and video files of each spec (`depthnet.runtime.frames.media_files`: a file,
    a folder searched recursively, or a glob), sorted and each once; FileNotFoundError naming
    a spec that gives none."""
    from depthnet.runtime.frames import media_files

    found: dict[Path, Path] = {}
    for spec in specs:
        files, reason = media_files(spec)
        if reason:
            raise FileNotFoundError(reason)
        for f, _ in files:
            found.setdefault(f.resolve(), f)
    return list(found.values())


def _frame_items(files: Sequence[Path]) -> tuple[list[tuple[Path, int | None]], list[str]]:
    """(file, frame index or None for an image) for every frame of ``files``; a video that
    cannot be opened or gives no frame count is named in the second list."""
    from depthnet.runtime.frames import VIDEO_EXTENSIONS

    items: list[tuple[Path, int | None]] = []
    bad: list[str] = []
    for f in files:
        if f.suffix.lower() not in VIDEO_EXTENSIONS:
            items.append((f, None))
            continue
        cap = cv2.VideoCapture(str(f))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
        cap.release()
        if count <= 0:
            bad.append(f"{f}: cannot open as a video (or it reports no frames)")
        items += [(f, i) for i in range(count)]
    return items, bad


def _read_frame(path: Path, index: int | None) -> np.ndarray:
    """One image file, or frame ``index`` of a video, as BGR uint8; `ImageError` if unreadable."""
    from depthnet.api import ImageError, read_image
    from depthnet.runtime.frames import as_bgr

    if index is None:
        return read_image(path)
    cap = cv2.VideoCapture(str(path))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, raw = cap.read()
    finally:
        cap.release()
    image, reason = as_bgr(raw) if ok else (None, "no frame decoded")
    if image is None:
        raise ImageError(f"{path}: frame {index} unreadable ({reason})")
    return image


def frames_from_images(
    specs: Sequence[str | Path], counts: Sequence[int], height: int, width: int, seed: int = 0
) -> tuple[list[list[np.ndarray]], list[str]]:
    """Disjoint sets of BGR uint8 HxW frames from the user's images and videos (``counts[i]``
    frames in set i: e.g. calibration, accuracy control, held-out error), for a model
    calibrated on the frames it will see rather than on the procedural rooms.

    The frames of `image_files(specs)` (an image is one frame, a video each of its frames) are
    taken evenly spaced over their sorted order (frames spread over a sequence or a flight, not
    neighbours), dealt to the sets in a ``seed``-ed random order, and resized to HxW. An
    unreadable file or frame is skipped, named in the second list, and the next unused frame
    taken in its place; ValueError if too few readable frames remain.
    """
    from depthnet.api import ImageError

    items, skipped = _frame_items(image_files(specs))
    need = int(sum(counts))
    where = ", ".join(map(str, specs))
    if len(items) < need:
        raise ValueError(
            f"{where}: {len(items)} frames in the image and video files, {need} needed ({list(counts)})"
        )
    chosen = np.unique(np.linspace(0, len(items) - 1, need).round().astype(int))
    taken = set(chosen.tolist())
    order = [int(i) for i in chosen] + [i for i in range(len(items)) if i not in taken]
    frames: list[np.ndarray] = []
    for i in order:
        if len(frames) == need:
            break
        try:
            image = _read_frame(*items[i])
        except ImageError as e:
            skipped.append(str(e))
            continue
        if image.shape[:2] != (height, width):
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
        frames.append(np.ascontiguousarray(image))
    if len(frames) < need:
        raise ValueError(
            f"{where}: {len(frames)} readable frames, {need} needed "
            f"({len(skipped)} unreadable, the first: {skipped[0]})"
        )
    perm = np.random.default_rng(seed).permutation(need)
    sets, start = [], 0
    for n in counts:
        sets.append([frames[int(j)] for j in perm[start : start + n]])
        start += n
    return sets, skipped


def convert_fp16(src: str | Path, dst: str | Path, *, keep_output_head_fp32: bool = False) -> None:
    """fp16 weights and activations with fp32 IO (onnxruntime.transformers.float16).

    The metadata is copied with ``precision=fp16``. ``keep_output_head_fp32`` keeps the final
    Sigmoid/Mul (x max_depth) in fp32: fp16 has 8 mm resolution at 8-16 m.
    """
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    proto = onnx.load(str(src))
    meta = DeployMetadata.from_props(props_of(proto), source=str(src))
    block_nodes = []
    if keep_output_head_fp32:
        block_nodes = _output_head_nodes(proto)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        proto16 = convert_float_to_float16(proto, keep_io_types=True, node_block_list=block_nodes or None)
    meta.precision = "fp16"
    write_metadata(proto16, meta)
    onnx.save(proto16, str(dst))


def _output_head_nodes(proto) -> list[str]:
    """Names of the nodes after the last Sigmoid (incl. it): sigmoid * max_depth [resize]."""
    nodes = list(proto.graph.node)
    idx = max((i for i, n in enumerate(nodes) if n.op_type == "Sigmoid"), default=None)
    if idx is None:
        return []
    for i, n in enumerate(nodes[idx:], start=idx):
        if not n.name:
            n.name = f"head_{i}"
    return [n.name for n in nodes[idx:]]


class _FrameReader:
    """onnxruntime CalibrationDataReader over prepared model inputs."""

    def __init__(self, inputs: list[dict[str, np.ndarray]]):
        self._it = iter(inputs)

    def get_next(self):
        return next(self._it, None)


@contextlib.contextmanager
def _quiet_logging():
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def quantize_int8(
    src: str | Path,
    dst: str | Path,
    *,
    mode: str = "dynamic",
    calibration_inputs: Sequence[np.ndarray] | None = None,
    op_types: Sequence[str] | None = ("MatMul",),
    per_channel: bool = True,
    workdir: str | Path | None = None,
) -> None:
    """int8 model with onnxruntime.quantization.

    ``mode="dynamic"``: int8 weights, activations quantised at run time (MatMulInteger /
    ConvInteger); no calibration. ``mode="static"``: QDQ format, uint8 activations with ranges
    from ``calibration_inputs`` (MinMax: the calibrator keeps per-tensor min/max only), int8 weights
    (per channel). ``op_types``: which ops to quantise (default MatMul only: int8 convolutions
    cost accuracy with trained weights - the SimpleGate decoder multiplies two quantised conv
    outputs - and ConvInteger is slow on CPU; docs/deployment.md section 4 has the numbers);
    LayerNorm, Softmax, GELU, Resize and the head stay fp32 either way. The metadata is copied
    with ``precision=int8_<mode>``.
    """
    import onnx
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_dynamic,
        quantize_static,
    )

    meta = read_metadata(src)
    ops = list(op_types) if op_types else None
    with warnings.catch_warnings(), _quiet_logging():
        warnings.simplefilter("ignore")
        if mode == "dynamic":
            quantize_dynamic(
                str(src),
                str(dst),
                op_types_to_quantize=ops,
                per_channel=per_channel,
                weight_type=QuantType.QInt8,
            )
        elif mode == "static":
            if not calibration_inputs:
                raise ValueError("static int8 quantisation needs calibration inputs")
            reader = _FrameReader([{meta.input_name: x} for x in calibration_inputs])
            quantize_static(
                str(src),
                str(dst),
                reader,
                quant_format=QuantFormat.QDQ,
                op_types_to_quantize=ops,
                per_channel=per_channel,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                calibrate_method=CalibrationMethod.MinMax,
                extra_options={"CalibTensorRangeSymmetric": False},
            )
        else:
            raise ValueError(f"int8 mode must be 'dynamic' or 'static', got {mode!r}")
    proto = onnx.load(str(dst))
    meta.precision = f"int8_{mode}"
    write_metadata(proto, meta)
    onnx.save(proto, str(dst))


def precision_variant_path(output: str | Path, precision: str) -> Path:
    """``model.onnx`` -> ``model.fp16.onnx`` / ``model.int8_dynamic.onnx`` ..."""
    output = Path(output)
    return output.with_name(f"{output.stem}.{precision}{output.suffix}")


def time_interleaved(
    paths: dict[str, Any], runs: int, warmup: int, pause: float = 0.0, log=None
) -> dict[str, list[float]]:
    """Latency (ms) of every path, timed round-robin: each round runs every path once, the
    starting path rotating, so all paths see the same background load over time (these
    machines are shared; timing the paths one after the other would compare load, not code).

    ``pause`` seconds of sleep before each timed call let the previous path's thread pool go
    idle: ONNX Runtime's intra-op threads and PyTorch's OpenMP threads spin-wait for a while
    after a run, and without a pause they take cores from whichever path runs next."""
    names = list(paths)
    for _ in range(warmup):
        for name in names:
            paths[name]()
    times: dict[str, list[float]] = {name: [] for name in names}
    for r in range(runs):
        if log is not None:
            log(f"  round {r + 1}/{runs}")
        for name in names[r % len(names) :] + names[: r % len(names)]:
            if pause:
                time.sleep(pause)
            t0 = time.perf_counter()
            paths[name]()
            times[name].append(1000.0 * (time.perf_counter() - t0))
    return times


def median_ms(runs: Mapping[str, Any], rounds: int = 5, pause: float = 0.1) -> dict[str, float]:
    """Median milliseconds of each zero-argument callable of `runs` (`time_interleaved`, one
    warm-up call each): the speed entry of an int8 error record."""
    times = time_interleaved(dict(runs), rounds, 1, pause)
    return {k: float(np.median(v)) for k, v in times.items()}


def measure_precision(
    fp32_path: str | Path, test_path: str | Path, frames: Sequence[np.ndarray], provider: str = "cpu"
) -> dict[str, float]:
    """Depth error of `test_path` against `fp32_path` over BGR frames (see `depth_error`)."""
    ref_model = OnnxDepthModel(fp32_path, provider)
    test_model = OnnxDepthModel(test_path, provider)
    return merge_errors([depth_error(ref_model.predict(f), test_model.predict(f)) for f in frames])


def make_reduced_precision(
    fp32_path: str | Path,
    precisions: Sequence[str],
    *,
    calibration_frames: Sequence[np.ndarray] = (),
    eval_frames: Sequence[np.ndarray] = (),
    int8_ops: Sequence[str] | None = ("MatMul",),
    provider: str = "cpu",
    fp16_head_fp32: bool = False,
) -> dict[str, dict[str, Any]]:
    """Write each reduced-precision variant next to the fp32 model and measure its error
    against it on ``eval_frames``; returns ``{precision: {"path", "abs_rel", ...}}``."""
    results = {}
    fp32 = OnnxDepthModel(fp32_path, provider)
    for precision in check_precisions(precisions):
        dst = precision_variant_path(fp32_path, precision)
        t0 = time.perf_counter()
        if precision == "fp16":
            convert_fp16(fp32_path, dst, keep_output_head_fp32=fp16_head_fp32)
        else:
            mode = precision.split("_")[1]
            calib = [fp32.graph_input(f) for f in calibration_frames] if mode == "static" else None
            quantize_int8(fp32_path, dst, mode=mode, calibration_inputs=calib, op_types=int8_ops)
        row: dict[str, Any] = {"path": str(dst), "convert_s": time.perf_counter() - t0}
        if eval_frames:
            try:
                row.update(measure_precision(fp32_path, dst, eval_frames, provider))
            except Exception as e:  # e.g. an fp16 kernel missing from this ORT build: report, go on
                row["error"] = f"{type(e).__name__}: {e}"
        if precision == "int8_static" and "abs_rel" in row:  # what `depthnet.runtime.auto` looks for
            from depthnet.runtime.auto import measured_on, speed_record, write_error_record
            from depthnet.runtime.cpu import detect

            x, _ = fp32.prepare(eval_frames[0])
            int8 = OnnxDepthModel(dst, provider)
            ms = median_ms({"int8": lambda m=int8, x=x: m.run(x), "fp32": lambda m=fp32, x=x: m.run(x)})
            row["speed"] = speed_record(detect().class_label, ms["int8"], ms["fp32"], "onnxruntime fp32")
            write_error_record(
                dst,
                row,
                frames=len(eval_frames),
                reference="fp32 ONNX Runtime",
                measured_on=measured_on(),
                model_sha256=file_sha256(fp32_path),
            )
        results[precision] = row
    return results


def format_precision_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    lines = [
        "| precision | abs rel vs fp32 | share within 1.25 | max abs (m) | mean abs (m) | non-finite |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        if "error" in r:
            lines.append(f"| {name} | failed: {r['error']} | | | | |")
            continue
        if "abs_rel" not in r:
            lines.append(f"| {name} | not measured | | | | |")
            continue
        lines.append(
            f"| {name} | {100 * r['abs_rel']:.4f}% | {100 * r['delta_1.25']:.2f}% | {r['max_abs']:.4f} | "
            f"{r['mean_abs']:.4f} | {r['nonfinite']} |"
        )
    return "\n".join(lines)
