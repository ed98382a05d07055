"""The pieces of ``bench/deploy.py``: the machine record, the FLOP floors, every deployment path
of one model at one frame size, the OpenVINO per-layer profile and the ground-station check.

A path is one way to run a network (backend + precision) on a prepared input: what is timed is
the network alone (`BenchPath.run`), its error is measured on whole frames (`BenchPath.predict`,
depth in metres at the frame's size) against the same model's fp32 depth in ONNX Runtime.
Backends: PyTorch (`depthnet.runtime.torch_runtime.TorchDepthModel`, fp32 and bf16
channels_last), ONNX Runtime (`depthnet.runtime.onnx_runtime.OnnxDepthModel`, fp32 and the
fp16 / int8 variants of `depthnet.export.variants`) and OpenVINO, called directly on the same
ONNX file (``INFERENCE_PRECISION_HINT`` f32 or bf16, shape fixed to the network size, one
compile per path; int8: NNCF post-training quantisation on calibration frames, the layers it
leaves unquantised in bf16).
"""

from __future__ import annotations

import ctypes
import gc
import os
import platform
import re
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from depthnet.camera import fit_size
from depthnet.export.variants import (
    convert_fp16,
    depth_error,
    merge_errors,
    precision_variant_path,
    quantize_int8,
    sample_frames,
)
from depthnet.inference import frame_to_tensor, network_input, predict_depth
from depthnet.models import count_parameters
from depthnet.runtime.cpu import detect, physical_cores  # noqa: F401  (physical_cores: for bench/deploy.py)
from depthnet.runtime.frames import depth_at
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.runtime.openvino_runtime import OV_PRECISIONS, shared_core
from depthnet.runtime.torch_runtime import TorchDepthModel
from depthnet.station.runner import RunnerOptions
from depthnet.station.runner import run as run_ground_station
from depthnet.station.sources import Frame, FrameSource

if TYPE_CHECKING:  # bench/int8_jobs.py (bench/ is on sys.path: bench/deploy.py puts it there)
    from int8_jobs import Quantiser

PRECISION_CLASS = {  # an ORT / PyTorch / OpenVINO precision -> the precision of its JSON record
    "fp32": "fp32",
    "bf16": "bf16",
    "fp16": "fp16",
    "fp16_head32": "fp16",
    "int8_dynamic": "int8",
    "int8_dynamic_matmul": "int8",
    "int8_static": "int8",
    "int8": "int8",
}
FLOOR_OF = {
    "fp32": "fp32",
    "bf16": "bf16",
    "fp16": "bf16",
    "int8": "int8",
}  # the matmul peak a precision is bound by


# ----------------------------------------------------------------------------- the machine
def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def host_record(load: tuple[float, float, float]) -> dict[str, Any]:
    """The head of a small bench's JSON: the CPU's name and features, its logical CPUs and the
    load average at the start."""
    return {
        "cpu": cpu_name(),
        "cpu_features": detect().to_dict(),
        "logical_cpus": os.cpu_count(),
        "load": load,
    }


def cpu_flags() -> list[str]:
    """The CPU's vector / matrix extensions that decide which precision is fast (py-cpuinfo's, via
    `depthnet.runtime.cpu.detect`)."""
    return sorted(detect().flags)


def rss_gib() -> float:
    """This process's resident memory (GiB), from /proc; 0 where it is not readable."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return 0.0


def release_memory() -> None:
    """Collect garbage and hand freed heap back to the OS (glibc keeps it otherwise): the
    quantisers' calibration passes leave gigabytes behind at 480x640."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def load_average() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def machine(threads: int) -> dict[str, Any]:
    import onnxruntime as ort

    record = {
        "cpu": cpu_name(),
        "logical_cpus": os.cpu_count(),
        "physical_cores": physical_cores(),
        "threads": threads,
        "flags": cpu_flags(),
        "memory_gib": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
        if hasattr(os, "sysconf")
        else None,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "onnxruntime": ort.__version__,
    }
    for name in ("openvino", "nncf"):
        try:
            record[name] = __import__(name).__version__
        except ImportError:
            record[name] = None
    record["cpu_features"] = detect(import_torch=True).to_dict()
    return record


def describe(m: dict[str, Any]) -> str:
    versions = ", ".join(f"{k} {m[k]}" for k in ("torch", "onnxruntime", "openvino", "nncf") if m.get(k))
    cls = m.get("cpu_features", {}).get("class_label")
    return (
        f"{m['cpu']} ({', '.join(m['flags']) or 'no AVX-512'}{'; class ' + cls if cls else ''}), {m['logical_cpus']} logical CPUs, "
        f"{m['physical_cores']} physical cores, {m['threads']} threads, {m['memory_gib']} GiB; {versions}"
    )


# ----------------------------------------------------------------------------- the floors (bench/floors.py measures them)
def floor_ms(flops: float, precision: str, peaks: dict[str, float]) -> float | None:
    peak = peaks.get(FLOOR_OF.get(precision, "fp32")) or peaks.get("bf16")
    return 1000.0 * flops / peak if peak else None


# ----------------------------------------------------------------------------- the paths
@dataclass
class BenchPath:
    label: str
    model: str  # depthnet_b4, "depthnet_b0 (decoder 32)", transformers GLPN-B4 ...
    size: tuple[int, int]  # the frame's (H, W)
    network_size: tuple[int, int]  # what the network is fed
    backend: str  # pytorch | onnxruntime | openvino
    precision: str  # fp32 | bf16 | fp16 | int8
    kind: str  # the path in words
    run: Callable[[], Any]  # the network alone on a prepared input (what is timed)
    flops: int
    weights: str  # trained | random
    predict: Callable[[np.ndarray], np.ndarray] | None = None  # frame -> depth; None: a reference
    deploy: Any = None  # a model the ground station runs (predict, meta, path, providers)
    info: dict[str, Any] = field(default_factory=dict)


def module_flops(net, x) -> tuple[int, dict[str, int]]:
    """FLOPs of ``net(x)`` in total and per module (`depthnet.models.count_flops`'s counter,
    with the math attention kernel so the attention matmuls are counted)."""
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        net(x)
    per_module = {name: sum(ops.values()) for name, ops in counter.get_flop_counts().items()}
    return int(counter.get_total_flops()), per_module


def head_share(per_module: dict[str, int], total: int) -> float | None:
    """The share of the FLOPs spent in the decoder's head (at the input's full resolution)."""
    heads = [v for k, v in per_module.items() if k.endswith("decoder.head")]
    return heads[0] / total if heads and total else None


def quarter_head(net):
    """A copy of a depthnet network with ``head_stride=4`` (the head on the stride-4 map, its
    logits upsampled x4) and the same weights: the head's FLOPs / 16. With another network's
    weights its depth is not that network's; trained with ``model.overrides.head_stride=4`` it is a
    model of its own (its accuracy: docs/runtime.md)."""
    import copy

    from depthnet.models.decoders import ASPPSimpleGateDecoder

    if type(net.decoder) is not ASPPSimpleGateDecoder:
        raise ValueError(f"quarter head: {type(net.decoder).__name__} is not the depthnet decoder")
    out = copy.deepcopy(net)
    out.config.head_stride = 4
    out.decoder.head_stride = 4
    return out


class OpenVinoPath:
    """One OpenVINO compile of an ONNX file (or of an NNCF-quantised model) at a fixed network
    size; ``meta`` / ``path`` / ``prepare`` come from the ONNX Runtime model of the same file, so
    the ground station can run it like an `OnnxDepthModel`."""

    def __init__(self, ov_model, hint: str, onnx_model: OnnxDepthModel, threads: int, perf_count=False):
        config = {
            "INFERENCE_PRECISION_HINT": hint,
            "INFERENCE_NUM_THREADS": int(threads),
            "PERFORMANCE_HINT": "LATENCY",
        }
        if perf_count:
            config["PERF_COUNT"] = True
        self.ov_model, self.hint, self.threads = ov_model, hint, threads  # to compile again, profiled
        self.perf_count = perf_count
        self.compiled = shared_core().compile_model(ov_model, "CPU", config)
        self.request = self.compiled.create_infer_request()
        self.output = self.compiled.output(0)
        self.onnx = onnx_model
        self.meta, self.path = onnx_model.meta, onnx_model.path
        self.providers = [f"OpenVINO CPU ({hint})"]

    def run(self, x: np.ndarray) -> np.ndarray:
        return self.request.infer({0: x})[self.output]

    def predict(self, frame_bgr: np.ndarray) -> np.ndarray:
        x, _ = self.onnx.prepare(frame_bgr)
        return depth_at(self.run(x)[0, 0], frame_bgr.shape[:2])


def read_ov_model(onnx_path: Path, network_size: tuple[int, int]):
    import openvino as ov

    m = shared_core().read_model(str(onnx_path))
    m.reshape({m.input(0): ov.PartialShape([1, 3, *network_size])})
    return m


@dataclass
class ComboSpec:
    """One model at one frame size, and which of its paths to build."""

    name: str  # the model's label
    net: Any  # the network (eval mode)
    size: tuple[int, int]
    weights: str
    onnx: Path  # its fp32 ONNX file (dynamic height and width)
    torch_precisions: Sequence[str] = ("fp32", "bf16")
    ort_precisions: Sequence[str] = ("fp32",)
    ov_precisions: Sequence[str] = ("fp32", "bf16", "int8")
    int8_ops: Sequence[str] | None = ("MatMul", "Conv")
    calibration_frames: int = 4
    eval_frames: int = 2
    suffix: str = ""  # added to each label (the sweep's "@240x320")
    experimental: bool = False  # a variant whose accuracy is not measured: never recommended


#: the paths whose model is quantised in the background (`int8_jobs.Quantiser`): backend,
#: precision -> the quantiser's kind
BACKGROUND = {("onnxruntime", "int8_static"): "ort_static", ("openvino", "int8"): "nncf"}


class ComboBuild:
    """The paths of one model at one frame size, built in two passes so that the int8
    quantisations run while the float paths are built: `start` submits them to the quantiser,
    `floats` builds every other path, `int8` collects them; `paths` keeps the order of the
    spec's precisions whatever the order they were built in."""

    def __init__(self, spec: ComboSpec, threads: int, log=print):
        self.spec, self.threads, self.log = spec, threads, log
        h, w = spec.size
        self.frame = sample_frames(1, h, w, seed=123, split="test")[0]
        self.x = network_input(frame_to_tensor(self.frame), spec.net, resize_to_multiple=True)
        self.net_size = tuple(self.x.shape[-2:])
        self.flops, per_module = module_flops(spec.net, self.x)
        self.eval_frames = sample_frames(spec.eval_frames, h, w, seed=0, split="val")
        self.calib_frames = sample_frames(spec.calibration_frames, h, w, seed=0, split="train")
        self.fp32 = OnnxDepthModel(spec.onnx, threads=threads)
        self.ref = [self.fp32.predict(f) for f in self.eval_frames]
        spread = np.concatenate([d.ravel() for d in self.ref])
        self.info = {
            "flops": self.flops,
            "params": count_parameters(spec.net),
            "network_size": list(self.net_size),
            "head_flops_share": head_share(per_module, self.flops),
            "fp32_depth": {k: float(getattr(spread, k)()) for k in ("min", "max", "mean", "std")},
        }
        ns = self.net_size
        log(
            f"{spec.name} {h}x{w} (network {ns[0]}x{ns[1]}): {self.flops / 1e9:.1f} GFLOP, head "
            f"{100 * (self.info['head_flops_share'] or 0):.0f} % of them; fp32 depth {spread.min():.2f}..{spread.max():.2f} m"
        )
        self._order = [("pytorch", p) for p in spec.torch_precisions]
        self._order += [("onnxruntime", p) for p in spec.ort_precisions]
        self._order += [("openvino", p) for p in spec.ov_precisions]
        self._built: list[tuple[int, BenchPath]] = []
        self._openvino = bool(spec.ov_precisions) and _has_openvino(log)
        self._built_at = time.perf_counter()

    @property
    def paths(self) -> list[BenchPath]:
        return [p for _, p in sorted(self._built, key=lambda item: item[0])]

    def _background(self) -> list[tuple[str, str, str]]:
        return [
            (backend, precision, BACKGROUND[(backend, precision)])
            for backend, precision in self._order
            if (backend, precision) in BACKGROUND and (backend != "openvino" or self._openvino)
        ]

    def start(self, quantiser: Quantiser) -> None:
        """Submit this combo's int8 quantisations (calibrated on the spec's train frames)."""
        jobs = self._background()
        if jobs:
            inputs = [self.fp32.graph_input(f) for f in self.calib_frames]
            ops = list(self.spec.int8_ops) if self.spec.int8_ops else None
            for _, _, kind in jobs:
                quantiser.submit(
                    kind, self.spec.onnx, self.net_size, inputs, ops if kind == "ort_static" else None
                )

    def add(self, backend, label, precision, kind, run, predict, deploy=None, **extra) -> BenchPath:
        spec = self.spec
        p = BenchPath(
            f"{spec.name}{spec.suffix} {label}",
            spec.name,
            spec.size,
            self.net_size,
            backend,
            PRECISION_CLASS[precision],
            kind,
            run,
            self.flops,
            spec.weights,
            predict,
            deploy,
            extra,
        )
        p.info.update(head_flops_share=self.info["head_flops_share"], experimental=spec.experimental)
        if predict is not None:
            errors = [depth_error(r, predict(f)) for r, f in zip(self.ref, self.eval_frames)]
            p.info.update(merge_errors(errors), error_frames=len(errors))
        self._built.append((self._order.index((backend, precision)), p))
        release_memory()
        self.log(f"  built {p.label} ({time.perf_counter() - self._built_at:.0f} s, RSS {rss_gib():.1f} GiB)")
        self._built_at = time.perf_counter()
        return p

    def floats(self) -> None:
        """Every path but the background ones: PyTorch, ONNX Runtime, OpenVINO."""
        self._built_at = time.perf_counter()
        for backend, precision in self._order:
            if (backend, precision) in BACKGROUND:
                continue
            if backend == "pytorch":
                self._torch(precision)
            elif backend == "onnxruntime":
                self._ort(precision)
            elif self._openvino:
                self._ov(precision)

    def int8(self, quantiser: Quantiser) -> None:
        """The background paths, each once its quantisation ends (a failure is logged)."""
        for backend, precision, kind in self._background():
            self._built_at = time.perf_counter()
            try:
                model_file, seconds = quantiser.result(kind, self.spec.onnx, self.net_size)
                self.log(
                    f"  quantised {self.spec.name}{self.spec.suffix} {kind} in {seconds:.0f} s (in the background)"
                )
            except Exception as e:
                self.log(f"{'ORT' if backend == 'onnxruntime' else 'OpenVINO'} {precision}: failed: {e}")
                continue
            if backend == "onnxruntime":
                self._ort(precision, model_file)
            else:
                self._ov(precision, model_file)

    def _torch(self, precision: str) -> None:
        spec = self.spec
        if precision == "fp32":  # the network itself, not a copy: one b4 less in memory

            def run(net=spec.net, xin=self.x):
                with torch.inference_mode():
                    return net(xin)

            def predict(f, net=spec.net):
                with torch.inference_mode():
                    return predict_depth(net, frame_to_tensor(f), resize_to_multiple=True)[0, 0].numpy()

            self.add("pytorch", "eager", "fp32", "PyTorch eager fp32", run, predict)
            return
        tm = TorchDepthModel(spec.net, precision, threads=self.threads)
        xin, _ = tm.prepare(self.frame)
        run = lambda tm=tm, xin=xin: tm.run(xin)  # noqa: E731
        kind = f"PyTorch eager {precision} (channels_last)"
        self.add("pytorch", f"PyTorch {precision} channels_last", precision, kind, run, tm.predict, tm)

    def _ort(self, precision: str, model_file: Path | None = None) -> None:
        spec = self.spec
        path = model_file or (
            spec.onnx if precision == "fp32" else precision_variant_path(spec.onnx, precision)
        )
        t0 = time.perf_counter()
        try:
            if model_file is not None:
                pass  # quantised in the background
            elif precision == "fp16":
                convert_fp16(spec.onnx, path)
            elif precision == "fp16_head32":
                convert_fp16(spec.onnx, path, keep_output_head_fp32=True)
            elif precision == "int8_dynamic_matmul":  # MatMul/Gemm only (ConvInteger is slow on CPU)
                quantize_int8(spec.onnx, path, mode="dynamic", op_types=["MatMul", "Gemm"])
            elif precision == "int8_dynamic":
                ops = list(spec.int8_ops) if spec.int8_ops else None
                quantize_int8(spec.onnx, path, mode="dynamic", op_types=ops)
            elif precision != "fp32":
                raise ValueError(f"unknown ONNX Runtime precision {precision}")
            m = self.fp32 if precision == "fp32" else OnnxDepthModel(path, threads=self.threads)
        except Exception as e:  # e.g. a kernel missing on this provider: reported, the bench goes on
            self.log(f"ORT {precision}: failed: {type(e).__name__}: {e}")
            return
        xin, _ = m.prepare(self.frame)
        kind = f"ORT {m.meta.precision} (all optimisations, {self.threads} threads)"
        run = lambda m=m, xin=xin: m.run(xin)  # noqa: E731
        self.add(
            "onnxruntime",
            f"ORT {precision}",
            precision,
            kind,
            run,
            m.predict,
            m,
            convert_s=time.perf_counter() - t0,
        )

    def _ov(self, precision: str, model_file: Path | None = None) -> None:
        t0 = time.perf_counter()
        try:
            if precision == "int8":
                n = len(self.calib_frames)
                float_layers = detect().float_precision  # the CPU's float, as auto runs it
                ov_model, hint = shared_core().read_model(str(model_file)), OV_PRECISIONS[float_layers]
                kind = f"OpenVINO NNCF int8 ({n} calibration frames, the rest {float_layers})"
            else:
                hint = OV_PRECISIONS[precision]
                ov_model, kind = read_ov_model(self.spec.onnx, self.net_size), f"OpenVINO {hint} hint"
            m = OpenVinoPath(ov_model, hint, self.fp32, self.threads)
        except Exception as e:
            self.log(f"OpenVINO {precision}: failed: {type(e).__name__}: {e}")
            return
        xin, _ = self.fp32.prepare(self.frame)
        run = lambda m=m, xin=xin: m.run(xin)  # noqa: E731
        self.add(
            "openvino",
            f"OpenVINO {precision}",
            precision,
            kind,
            run,
            m.predict,
            m,
            hint=hint,
            convert_s=time.perf_counter() - t0,
        )


def _has_openvino(log) -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        log("OpenVINO paths skipped: openvino is not installed (pip install openvino nncf)")
        return False
    return True


def reference_path(label, net, frame, like, weights="random") -> BenchPath:
    """An eager fp32 network of another architecture (GLPN-B4, glpdepth_b4): timed, no error.
    Its input is normalised with its own model config, else (GLPN) like the network ``like``."""
    norm = net if hasattr(net, "config") and hasattr(net.config, "input_mean") else like
    xin = network_input(frame_to_tensor(frame), norm, resize_to_multiple=True)
    flops, _ = module_flops(net, xin)

    def run(net=net, xin=xin):
        with torch.inference_mode():
            net(xin)

    h, w = frame.shape[:2]
    return BenchPath(
        label,
        label.replace(" eager", ""),
        (h, w),
        tuple(xin.shape[-2:]),
        "transformers" if "transformers" in label else "pytorch",
        "fp32",
        "PyTorch eager fp32",
        run,
        flops,
        weights,
        info={"params": count_parameters(net)},
    )


def sizes_of(text: str) -> list[tuple[int, int]]:
    """``480x640,240x320`` -> [(480, 640), (240, 320)] (frame sizes; the network gets `fit_size`)."""
    out = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        h, w = (int(v) for v in part.lower().split("x"))
        if h < 32 or w < 32:
            raise ValueError(f"frame size {part}: each side must be >= 32")
        out.append((h, w))
    return out


def network_size(h: int, w: int) -> tuple[int, int]:
    return (h, w) if h % 32 == 0 and w % 32 == 0 else fit_size(h, w)


# ----------------------------------------------------------------------------- the profile
def group_of(node_name: str) -> str:
    """``/model/encoder/block3.12/attn/q/MatMul`` -> ``encoder/block3``; ``/model/decoder/head/...``
    -> ``decoder/head``; nodes outside the model's modules -> ``other``."""
    parts = [p for p in node_name.split("/") if p]
    if len(parts) < 3 or parts[0] != "model":
        return "other"
    block = re.sub(r"\.\d+$", "", parts[2])
    return f"{parts[1]}/{block}"


def ov_profile(path: OpenVinoPath, x: np.ndarray, runs: int = 3, top: int = 12) -> dict[str, Any]:
    """Per-layer time of ``path`` (compiled again with PERF_COUNT unless it was), the median of
    ``runs`` inferences: by module group (`group_of`), by layer type, and the slowest layers."""
    hint = path.hint
    m = (
        path
        if path.perf_count
        else OpenVinoPath(path.ov_model, hint, path.onnx, path.threads, perf_count=True)
    )
    m.run(x)
    per_node: dict[str, list[float]] = defaultdict(list)
    types: dict[str, tuple[str, str]] = {}
    walls = []
    for _ in range(runs):
        t0 = time.perf_counter()
        m.run(x)
        walls.append(1000 * (time.perf_counter() - t0))
        for p in m.request.get_profiling_info():
            per_node[p.node_name].append(1000 * p.real_time.total_seconds())
            types[p.node_name] = (p.node_type, p.exec_type)
    node_ms = {k: statistics.median(v) for k, v in per_node.items()}
    total = sum(node_ms.values())
    by_group: dict[str, float] = defaultdict(float)
    by_type: dict[str, float] = defaultdict(float)
    for k, v in node_ms.items():
        by_group[group_of(k)] += v
        by_type[types[k][0]] += v
    order = lambda d: dict(sorted(((k, round(v, 2)) for k, v in d.items()), key=lambda kv: -kv[1]))  # noqa: E731
    slowest = sorted(node_ms.items(), key=lambda kv: -kv[1])[:top]
    return {
        "hint": hint,
        "wall_ms": statistics.median(walls),
        "layers_ms": round(total, 2),
        "by_module": order(by_group),
        "by_type": order(by_type),
        "slowest": [
            {"layer": k, "type": types[k][0], "kernel": types[k][1], "ms": round(v, 2)} for k, v in slowest
        ],
    }


# ----------------------------------------------------------------------------- the ground station
class MemorySource(FrameSource):
    """In-order frames from memory, as fast as they are asked for: a stream faster than any model."""

    name = "frames in memory"

    def __init__(self, frames: Sequence[Frame]):
        self.frames = list(frames)

    def __iter__(self):
        for f in self.frames:
            yield replace(f, capture_time=time.perf_counter(), detections=list(f.detections or []))
        self.end_reason = "end of frames"


def ground_station_rate(model, frames: Sequence[Frame], pipeline: bool) -> dict[str, Any]:
    """The ground station's loop (`depthnet.station.runner.run`: box read-outs, JSON lines
    to the null device) on ``frames`` from memory (e.g. the synthetic rooms with their boxes):
    its publication rate against 1 / inference time."""
    with open(os.devnull, "w") as out:
        summary = run_ground_station(
            model, MemorySource(frames), options=RunnerOptions(log_every=0, pipeline=pipeline), out=out
        )
    return {
        "pipeline": pipeline,
        "frames": summary.frames_processed,
        "boxes": summary.boxes,
        "publication_hz": summary.publication_rate_hz,
        "inference_hz": summary.inference_hz,
        "rate_vs_inference": summary.rate_vs_inference,
        "stage_ms": {k: v["mean"] for k, v in summary.stage_ms.items()},
    }
