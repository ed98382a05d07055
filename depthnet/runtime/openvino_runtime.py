"""OpenVINO side of the deployment: `OpenVinoDepthModel` and the export-time parity check (torch-free).

OpenVINO (the ``[openvino]`` extra) runs the ONNX file written by the exporter as it is, or an
OpenVINO IR (``.xml`` + ``.bin``, e.g. the NNCF int8 variants of `depthnet.export.nncf_quant`).
The depthnet metadata travels in both: OpenVINO's ONNX reader keeps ``metadata_props`` in the
model's ``rt_info["framework"]`` and the IR writer saves that section, so one reader serves both.

Precisions are OpenVINO's ``INFERENCE_PRECISION_HINT``: ``fp32`` (``f32``, set explicitly: the
CPU plugin's default on AMX / AVX-512-BF16 CPUs is bf16) and ``bf16``. For an int8 IR the hint
is the precision of the layers left in floating point. The compiled blob is cached on disk
(OpenVINO's ``CACHE_DIR``, given to each compile): a later start loads it instead of compiling
again (reading the model file itself is not cached).

All OpenVINO work of the package goes through one ``Core`` per process, `shared_core`, never
released before exit: each Core loads its own CPU plugin, and the plugin's alternate signal stack
goes stale when two of them are released in the order they were made (see `shared_core`).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthnet.camera import NYU_HEIGHT, NYU_WIDTH
from depthnet.errors import ModelInputError, ParityError, ProviderUnavailableError
from depthnet.runtime.contract import DeployMetadata
from depthnet.runtime.frames import (
    UINT8_RESIZE_WARNING,
    ExportedModelSizing,
    bgr_affine,
    check_frame,
    depth_at,
    network_part_agrees,
    normalized_nchw,
    ramp_frame,
    resize_bilinear,
)
from depthnet.runtime.onnx_runtime import make_session

#: depthnet precision name -> OpenVINO ``INFERENCE_PRECISION_HINT``
OV_PRECISIONS = {"fp32": "f32", "bf16": "bf16"}
SHAPES = ("static", "dynamic")
DEFAULT_STATIC_SIZE = (NYU_HEIGHT, NYU_WIDTH)  # the drone camera's 480x640
_INSTALL_HINT = "install the [openvino] extra (pip install openvino nncf)"
_FRAMEWORK = "framework"  # the rt_info section holding the ONNX metadata_props
#: OpenVINO's ops for `depthnet.inference.FramePreprocess` (BHWC BGR uint8 -> BCHW RGB float)
_PREPROCESS_OPS = {
    "Unsqueeze",
    "Transpose",
    "Slice",
    "StridedSlice",
    "Gather",
    "Convert",
    "Multiply",
    "Add",
    "Reshape",
}

log = logging.getLogger(__name__)


def openvino_available() -> bool:
    """Whether the ``openvino`` package can be imported."""
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def _openvino():
    try:
        import openvino
    except ImportError as e:
        raise ProviderUnavailableError(
            f"the OpenVINO backend needs the openvino package: {_INSTALL_HINT}"
        ) from e
    return openvino


_CORE = None
_CORE_LOCK = threading.Lock()


def shared_core():
    """The process's one OpenVINO ``Core``: made at the first call, kept until the process exits.

    OpenVINO 2026.5's CPU plugin, when a Core loads it, gives the calling thread an alternate
    signal stack (``sigaltstack``) of its own; when the plugin goes (its Core and its last
    compiled model released) it puts back the stack it found, but only if its own is still the
    current one. Two Cores released in the order they were made thus leave the thread's alternate
    stack pointing at the first plugin's unmapped memory, and as CPython installs its signal
    handlers with ``SA_ONSTACK``, the next Ctrl-C, SIGTERM or DataLoader SIGCHLD ends the process
    with a segmentation fault. One Core never released loads the plugin once and its stack stays
    valid. The CPU plugin is loaded here, at once, so its stack is the first one: a Core made
    later elsewhere (NNCF makes its own, see `signal_stack_kept`) saves this valid one and puts it
    back. Thread-safe; a per-model setting goes in the compile config, never on this Core.
    """
    global _CORE
    with _CORE_LOCK:
        if _CORE is None:
            core = _openvino().Core()
            core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")  # loads the CPU plugin now
            _CORE = core
        return _CORE


class _StackT(ctypes.Structure):
    """``stack_t`` of <signal.h> (Linux): base, flags, size."""

    _fields_ = [("ss_sp", ctypes.c_void_p), ("ss_flags", ctypes.c_int), ("ss_size", ctypes.c_size_t)]


_SS_ONSTACK = 1
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _sigaltstack(new: _StackT | None = None) -> _StackT | None:
    """The calling thread's alternate signal stack (after installing `new`, if given); None
    where there is no ``sigaltstack`` to call (not Linux)."""
    if _LIBC is None:
        return None
    old = _StackT()
    if _LIBC.sigaltstack(ctypes.byref(new) if new is not None else None, ctypes.byref(old)) != 0:
        raise OSError(ctypes.get_errno(), "sigaltstack failed")
    return old


@contextlib.contextmanager
def signal_stack_kept() -> Iterator[None]:
    """The calling thread's alternate signal stack as it was before the block, put back after it
    if the block changed it. For code that makes OpenVINO Cores of its own (NNCF's engines,
    one Core per calibration or validation model, released in any order): what was current
    before the block is still valid after it, whereas what those Cores leave may be freed (see
    `shared_core`). A Core still alive after the block finds another stack current when it goes
    and leaves it in place. Nothing is done off Linux or while a signal handler runs on it."""
    before = _sigaltstack()
    try:
        yield
    finally:
        after = _sigaltstack()
        if before is not None and after is not None and not after.ss_flags & _SS_ONSTACK:
            if bytes(after) != bytes(before):
                _sigaltstack(before)


def default_cache_dir(path: str | Path) -> Path:
    """``model.onnx`` -> ``model.openvino_cache/`` next to it (the compiled blobs, one per shape/precision)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.openvino_cache")


def read_ov_metadata(model, source: str = "model") -> DeployMetadata:
    """The `DeployMetadata` kept in an ``ov.Model``'s ``rt_info["framework"]``."""
    props = {}
    for key in DeployMetadata.__dataclass_fields__:
        if model.has_rt_info([_FRAMEWORK, key]):
            props[key] = model.get_rt_info([_FRAMEWORK, key]).astype(str)
    return DeployMetadata.from_props(props, source=source)


def write_ov_metadata(model, meta: DeployMetadata) -> None:
    """Store `meta` in an ``ov.Model``'s ``rt_info["framework"]`` (saved with the IR)."""
    for key, value in meta.to_props().items():
        model.set_rt_info(value, [_FRAMEWORK, key])


def network_part(model):
    """A copy of a frame-input ``ov.Model`` past its embedded pre-processing, or None.

    OpenVINO's counterpart of `depthnet.runtime.onnx_runtime.network_part`, on the model as
    OpenVINO reads it (an ONNX file or an IR: the NNCF int8 variants too). The pre-processing is
    the chain from the uint8 ``(H, W, 3)`` frame to its normalising ``Add``; the copy takes that
    ``Add``'s tensor as a float32 ``(1, 3, H, W)`` RGB input (`normalized_nchw`), and a read of the
    frame's shape reads the same numbers off the new input. None when the graph is not of that form.
    """
    ov = _openvino()
    from openvino import opset13 as ops

    model = model.clone()
    source = model.get_parameters()[0]

    def users(output):
        return [i.get_node() for i in output.get_target_inputs()]

    shapes = [n for n in users(source.output(0)) if n.get_type_name() == "ShapeOf"]
    tensor, seen_mul, found = source.output(0), False, None
    for step in range(len(_PREPROCESS_OPS) + 4):
        nodes = [n for n in users(tensor) if step > 0 or n.get_type_name() != "ShapeOf"]
        if len(nodes) != 1 or nodes[0].get_type_name() not in _PREPROCESS_OPS:
            return None
        node = nodes[0]
        tensor = node.output(0)
        seen_mul = seen_mul or node.get_type_name() == "Multiply"
        if node.get_type_name() == "Add" and seen_mul:
            found = node
            break
    if found is None:
        return None
    dims = (
        [1, 3, -1, -1]
        if source.get_partial_shape().is_dynamic
        else [1, 3, *source.get_partial_shape().to_shape()[:2]]
    )
    new = ops.parameter(ov.PartialShape(dims), ov.Type.f32, name="network_input")
    for target in list(found.output(0).get_target_inputs()):
        target.replace_source_output(new.output(0))
    for shape in shapes:  # ShapeOf(frame) of (H, W, 3) = ShapeOf(input)[[2, 3, 1]] of (1, 3, H, W)
        nchw = ops.shape_of(new, shape.get_output_element_type(0))
        hwc = ops.gather(nchw, ops.constant(np.array([2, 3, 1], np.int64)), ops.constant(np.int64(0)))
        for target in list(shape.output(0).get_target_inputs()):
            target.replace_source_output(hwc.output(0))
    try:
        return ov.Model(model.get_results(), [new], f"{model.get_friendly_name()}_network")
    except Exception:  # the frame is read elsewhere too: no cut
        return None


def _cpu_caps(core=None) -> list[str]:
    return list((core or shared_core()).get_property("CPU", "OPTIMIZATION_CAPABILITIES"))


def bf16_supported(core=None) -> bool:
    """Whether OpenVINO's CPU plugin runs bf16 here (``BF16`` in its ``OPTIMIZATION_CAPABILITIES``)."""
    return "BF16" in _cpu_caps(core)


def compile_config(precision: str = "fp32", threads: int | None = None, core=None) -> dict[str, Any]:
    """The CPU plugin's compile options for one-frame-at-a-time latency in `precision`.

    bf16 on a CPU without BF16 support raises `ProviderUnavailableError` (OpenVINO would
    otherwise quietly run fp32).
    """
    if precision not in OV_PRECISIONS:
        raise ValueError(f"OpenVINO precision must be one of {sorted(OV_PRECISIONS)}, got {precision!r}")
    if precision == "bf16" and not bf16_supported(core):
        caps = _cpu_caps(core)
        raise ProviderUnavailableError(
            f"OpenVINO bf16 needs a CPU with AMX or AVX-512-BF16; this one offers {', '.join(caps)}"
        )
    config: dict[str, Any] = {
        "INFERENCE_PRECISION_HINT": OV_PRECISIONS[precision],
        "PERFORMANCE_HINT": "LATENCY",
    }
    if threads:
        config["INFERENCE_NUM_THREADS"] = int(threads)
    return config


class OpenVinoDepthModel(ExportedModelSizing):
    """An exported depthnet model (ONNX or OpenVINO IR) run by OpenVINO, with the interface of
    `OnnxDepthModel` (``meta``, ``path``, ``providers``, ``prepare``, ``run``, ``predict``).

    ``precision``: fp32 | bf16 (the inference precision hint; see the module docstring).
    ``shape="static"``: the model is reshaped to batch 1 at ``size`` (default 480x640, rounded by
    the model's own size rule) and compiled once; ``size=None`` compiles at the first frame's
    size instead (a stream keeps its size). Frames of another size are then resized to it and
    the depth back, like a static ONNX input. ``shape="dynamic"``: any size (and batch) the
    graph takes, compiled once for all. ``cache_dir``: where the compiled model is cached
    (default `default_cache_dir(path)`; ``cache=False`` for none). ``threads``: inference
    threads (None: OpenVINO's default, the physical cores). ``compile_s`` is the time the last
    compile took and ``loaded_from_cache`` whether it was a cache hit.

    Each device and precision gets its own subfolder of the cache: OpenVINO 2026.5's cache key
    leaves out ``INFERENCE_PRECISION_HINT``, and a bf16 compile that loads the fp32 blob of the
    same model returns NaN everywhere (tests/test_openvino.py keeps this covered).
    """

    def __init__(
        self,
        path: str | Path,
        precision: str = "fp32",
        *,
        cache_dir: str | Path | None = None,
        cache: bool = True,
        shape: str = "static",
        size: Sequence[int] | None = DEFAULT_STATIC_SIZE,
        threads: int | None = None,
        device: str = "CPU",
    ):
        ov = _openvino()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"model not found: {path}")
        if shape not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")
        self.path, self.precision, self.shape, self.device = path, precision, shape, device
        self._core = shared_core()
        self._config = compile_config(precision, threads, self._core)
        try:
            self._model = self._core.read_model(str(path))
        except Exception as e:  # a truncated file, a non-model, an IR without its .bin
            raise ModelInputError(f"{path}: cannot load with OpenVINO ({type(e).__name__}: {e})") from e
        self.meta = read_ov_metadata(self._model, source=str(path))
        self._check_input()
        self.file_precision = self.meta.precision  # fp32, or an int8 IR's int8_nncf / int8_nncf_acc
        if self.meta.precision == "fp32":  # what runs, like TorchDepthModel's meta
            self.meta.precision = precision
        self.cache_dir = self._set_cache(cache_dir, cache)
        self._affine = bgr_affine(self.meta.input_mean, self.meta.input_std)
        self.static_size: tuple[int, int] | None = None
        self.compiled = self.request = None
        self._network: tuple[Any, Any] | bool | None = None  # the network part's (compiled, request)
        self.compile_s, self.loaded_from_cache = 0.0, False
        if shape == "dynamic":
            self._compile()
        elif size is not None:
            self._compile(self.model_size(int(size[0]), int(size[1])))
        self._version = ov.get_version().split("-")[0]

    def _check_input(self) -> None:
        if len(self._model.inputs) != 1:
            raise ModelInputError(f"{self.path}: expected one input, the model has {len(self._model.inputs)}")
        inp = self._model.inputs[0]
        expected = {"uint8": ("u8", 3), "float32": ("f32", 4)}[self.meta.input_dtype]
        actual = (inp.get_element_type().get_type_name(), inp.get_partial_shape().rank.get_length())
        if actual != expected:
            raise ModelInputError(
                f"{self.path}: metadata promises a {self.meta.input_dtype} {self.meta.input_layout} input "
                f"but the graph input is {actual[0]} of rank {actual[1]}"
            )

    def _set_cache(self, cache_dir, cache: bool) -> Path | None:
        if not cache:
            return None
        root = Path(cache_dir) if cache_dir is not None else default_cache_dir(self.path)
        sub = root / f"{self.device.lower()}_{self.precision}"
        try:
            sub.mkdir(parents=True, exist_ok=True)
        except OSError as e:  # e.g. a model on a read-only mount: run, only without the cache
            warnings.warn(f"OpenVINO model cache disabled: cannot create {sub}: {e}", stacklevel=3)
            return None
        return sub  # given to each compile: the Core is shared by every model of the process

    def _compile_options(self) -> dict[str, Any]:
        """`compile_config`'s options with this model's cache folder (the part shares it: its own graph, its own key)."""
        return dict(self._config, **({"CACHE_DIR": str(self.cache_dir)} if self.cache_dir else {}))

    def _compile(self, size: tuple[int, int] | None = None) -> None:
        """Compile for a static (H, W) network size, or for the dynamic graph (None)."""
        if size is not None:
            h, w = size
            self._model.reshape([h, w, 3] if self.meta.embedded_preprocessing else [1, 3, h, w])
            self.static_size = (int(h), int(w))
        t0 = time.perf_counter()
        self.compiled = self._core.compile_model(self._model, self.device, self._compile_options())
        self.compile_s = time.perf_counter() - t0
        self.request = self.compiled.create_infer_request()
        self.loaded_from_cache = bool(self.compiled.get_property("LOADED_FROM_CACHE"))
        self.inference_precision = self.compiled.get_property("INFERENCE_PRECISION_HINT").get_type_name()

    @property
    def providers(self) -> list[str]:
        """One line saying what runs (like ONNX Runtime's provider list)."""
        if self.static_size:
            where = f"static {self.static_size[0]}x{self.static_size[1]}"
        else:
            where = "dynamic" if self.shape == "dynamic" else "static, compiled at the first frame"
        what = (
            self.precision
            if self.file_precision == "fp32"
            else f"{self.file_precision} (float layers {self.precision})"
        )
        return [f"OpenVINO {self._version} {self.device} {what}, {where}"]

    def prepare(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """The model input for one frame (and the size it was resized to): the uint8 frame for a
        frame-input graph that takes its size, else the float32 normalised NCHW input (of the
        graph, or of its `network_part` for frame-input models: resized in float, like every
        other backend)."""
        check_frame(frame_bgr)
        size = self.model_size(*frame_bgr.shape[:2])
        if not self.meta.embedded_preprocessing:
            return normalized_nchw(frame_bgr, self._affine, size), size
        if size == tuple(frame_bgr.shape[:2]):
            return np.ascontiguousarray(frame_bgr), size
        if self._network_request(size) is not None:
            return normalized_nchw(frame_bgr, self._affine, size), size
        return np.ascontiguousarray(resize_bilinear(frame_bgr, size)), size

    def run(self, model_input: np.ndarray) -> np.ndarray:
        """The graph on a prepared input (a static model not yet compiled is compiled at its size);
        the output array is the caller's (copied from the request)."""
        if self.meta.embedded_preprocessing and model_input.dtype == np.float32:
            request = self._network_request(tuple(model_input.shape[2:4]))
            if request is None:
                raise ModelInputError(
                    f"{self.path}: a float input, but the network part of this frame graph cannot run alone"
                )
            request.infer({0: model_input}, share_inputs=True)
            return request.get_output_tensor(0).data.copy()
        if self.compiled is None:
            spatial = model_input.shape[:2] if self.meta.embedded_preprocessing else model_input.shape[2:4]
            self._compile(tuple(spatial))
        self.request.infer({0: model_input}, share_inputs=True)
        return self.request.get_output_tensor(0).data.copy()

    def _network_request(self, size: tuple[int, int]):
        """The infer request of this frame model's `network_part` (compiled at `size` for a static
        model, dynamic otherwise), or None (warned once)."""
        if self._network is None:
            self._network = self._build_network_part(size) or False
        return self._network[1] if self._network else None

    def _build_network_part(self, size: tuple[int, int]):
        part = network_part(self._model)
        if part is not None:
            static = self.shape == "static"
            if static:
                part.reshape([1, 3, *size])
            compiled = self._core.compile_model(part, self.device, self._compile_options())
            request = compiled.create_infer_request()
            # the cut must compute what the whole graph computes, on a size the graph takes
            frame = ramp_frame(size if static else self.model_size(64, 64))
            whole = self.run(frame)
            request.infer({0: normalized_nchw(frame, self._affine, frame.shape[:2])})
            cut = request.get_output_tensor(0).data
            if network_part_agrees(whole, cut, self.file_precision):
                return compiled, request
            reason = "its network part does not compute what the whole graph computes"
        else:
            reason = "its network part cannot be run alone"
        log.warning(UINT8_RESIZE_WARNING, self.path, reason)
        return None

    def predict(self, frame_bgr: np.ndarray) -> np.ndarray:
        """HxW float32 depth (metres) for one BGR uint8 frame."""
        x, _ = self.prepare(frame_bgr)
        return depth_at(self.run(x)[0, 0], frame_bgr.shape[:2])

    def predict_batch(self, frames_bgr) -> list[np.ndarray]:
        """`predict` for each frame, one at a time (one compiled request, batch 1)."""
        return [self.predict(f) for f in frames_bgr]


def random_inputs(meta: DeployMetadata, sizes: Iterable[Sequence[int]], *, seed: int = 0, batch: int = 1):
    """``(h, w, batch, input)`` test inputs of an exported model: a random uint8 BGR frame for the
    frame models, else a random [0, 1] RGB batch normalised with the model's statistics (the
    second size with batch + 1, to exercise the dynamic batch axis, as the ORT parity does)."""
    rng = np.random.default_rng(seed)
    mean = np.asarray(meta.input_mean, np.float32).reshape(1, 3, 1, 1)
    std = np.asarray(meta.input_std, np.float32).reshape(1, 3, 1, 1)
    for i, (h, w) in enumerate(sizes):
        h, w = int(h), int(w)
        if meta.embedded_preprocessing:
            yield h, w, 1, rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        else:
            b = batch if i == 0 else batch + 1
            yield h, w, b, ((rng.random((b, 3, h, w), dtype=np.float32) - mean) / std).astype(np.float32)


def openvino_parity(
    onnx_path: str | Path,
    meta: DeployMetadata,
    sizes: Iterable[Sequence[int]],
    *,
    atol: float,
    seed: int = 0,
    batch: int = 1,
    provider: str = "cpu",
) -> list[dict[str, Any]]:
    """Max |OpenVINO fp32 - ONNX Runtime fp32| (metres) per input size, on one dynamic-shape
    OpenVINO compile (no disk cache) of the ONNX file."""
    session = make_session(onnx_path, provider)
    ov_model = OpenVinoDepthModel(onnx_path, "fp32", shape="dynamic", cache=False)
    rows = []
    for h, w, b, feed in random_inputs(meta, sizes, seed=seed, batch=batch):
        ref = session.run(None, {session.get_inputs()[0].name: feed})[0]
        t0 = time.perf_counter()
        out = ov_model.run(feed)
        ms = 1000 * (time.perf_counter() - t0)
        if out.shape != ref.shape:
            raise ParityError(
                f"OpenVINO output shape {out.shape} != ONNX Runtime {ref.shape} for input {h}x{w}"
            )
        err = float(np.max(np.abs(out.astype(np.float64) - ref)))
        rows.append(
            {"height": h, "width": w, "batch": b, "max_abs_m": err, "ok": bool(err <= atol), "ov_ms": ms}
        )
    return rows


def report_openvino_parity(
    onnx_path: str | Path,
    meta: DeployMetadata,
    parity_cfg,
    echo: Callable[[str], None],
    provider: str = "cpu",
) -> list[dict[str, Any]]:
    """`openvino_parity` with the exporter's ``parity`` options, one printed line per size."""
    rows = openvino_parity(
        onnx_path,
        meta,
        parity_cfg.sizes,
        atol=parity_cfg.atol,
        seed=parity_cfg.seed,
        batch=parity_cfg.batch,
        provider=provider,
    )
    for r in rows:
        echo(
            f"parity {r['height']}x{r['width']} batch {r['batch']}: max |OpenVINO fp32 - ORT| = "
            f"{r['max_abs_m']:.2e} m (tolerance {parity_cfg.atol:g}) {'ok' if r['ok'] else 'FAILED'}"
        )
    return rows
