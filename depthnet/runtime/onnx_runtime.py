"""ONNX Runtime side of the deployment: sessions and `OnnxDepthModel` (torch-free).

`OnnxDepthModel` takes everything it needs from the metadata written at export
(`depthnet.runtime.contract`); the host-side pre-processing is numpy/cv2
(`depthnet.runtime.frames`), so the ground station runs an exported model without PyTorch.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from pathlib import Path

import numpy as np

from depthnet.camera import NYU_HEIGHT, NYU_WIDTH, SIZE_MULTIPLE
from depthnet.errors import ModelInputError, ProviderUnavailableError
from depthnet.runtime.contract import DeployMetadata
from depthnet.runtime.frames import (
    UINT8_RESIZE_WARNING,
    ExportedModelSizing,
    bgr_affine,
    check_frame,
    depth_at,
    network_part_agrees,
    network_size,
    normalized_nchw,
    ramp_frame,
    resize_bilinear,
)

#: ONNX Runtime execution providers by short name; a list is tried in order, CPU last.
PROVIDERS = {
    "cpu": ["CPUExecutionProvider"],
    "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"],
    "tensorrt": ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"],
}

log = logging.getLogger(__name__)

_PROVIDER_HINTS = {
    "cuda": "install onnxruntime-gpu with a matching CUDA/cuDNN (pip uninstall onnxruntime; pip install onnxruntime-gpu)",
    "tensorrt": "install onnxruntime-gpu built with TensorRT and the TensorRT libraries (docs/runtime.md)",
}


def trt_cache_dir(path: str | Path) -> Path:
    """``model.onnx`` -> ``model.trt_cache/`` next to it: TensorRT engines and timing cache."""
    path = Path(path)
    return path.with_name(f"{path.stem}.trt_cache")


def provider_options(
    provider: str,
    *,
    input_name: str | None = None,
    input_shape: tuple[int, ...] | None = None,
    fp16: bool = False,
    cache_dir: str | Path | None = None,
    device_id: int = 0,
) -> list[dict]:
    """The options of each execution provider in ``PROVIDERS[provider]``, in the same order.

    CUDA: ``cudnn_conv_algo_search=EXHAUSTIVE`` (the fastest convolution per input shape is
    searched once; a ground station keeps one frame size). TensorRT: ``fp16`` builds fp16
    engines (``trt_fp16_enable``); ``cache_dir`` keeps the built engines and the timing cache
    on disk (``trt_engine_cache_*``, ``trt_timing_cache_*``; building takes minutes, loading
    seconds); ``input_name`` + ``input_shape`` give one optimisation profile with min = opt =
    max at that shape (e.g. ``image`` 1x3x480x640), so the engine is built for the ground
    station's frame size at session creation rather than at the first frame. fp16 on the
    CUDA provider is the fp16 ONNX variant of the export (``precisions=[fp16]``).
    """
    key = provider.lower()
    if key not in PROVIDERS:
        raise ValueError(f"provider must be one of {sorted(PROVIDERS)}, got {provider!r}")
    cuda = {"device_id": int(device_id), "cudnn_conv_algo_search": "EXHAUSTIVE"}
    if key == "cpu":
        return [{}]
    if key == "cuda":
        return [cuda, {}]
    trt: dict = {"device_id": int(device_id), "trt_fp16_enable": bool(fp16)}
    if cache_dir is not None:
        trt.update(
            trt_engine_cache_enable=True,
            trt_engine_cache_path=str(cache_dir),
            trt_timing_cache_enable=True,
            trt_timing_cache_path=str(cache_dir),
        )
    if input_name is not None and input_shape is not None:
        dims = f"{input_name}:{'x'.join(str(int(d)) for d in input_shape)}"
        trt.update(trt_profile_min_shapes=dims, trt_profile_opt_shapes=dims, trt_profile_max_shapes=dims)
    return [trt, cuda, {}]


def profile_shape(path: str | Path, size: tuple[int, int]) -> tuple[str, tuple[int, ...]]:
    """The graph input's name and its batch-1 shape at the network size ``size`` (H, W):
    ``(1, 3, H, W)`` for a float NCHW input, ``(H, W, 3)`` for a uint8 frame input."""
    import onnx  # optional at import time: only the TensorRT profile reads the graph here

    inp = onnx.load(str(path), load_external_data=False).graph.input[0]
    rank = len(inp.type.tensor_type.shape.dim)
    h, w = (int(v) for v in size)
    return inp.name, ((h, w, 3) if rank == 3 else (1, 3, h, w))


def make_session(
    path: str | Path | bytes,
    provider: str = "cpu",
    *,
    threads: int | None = None,
    optimization: str = "all",
    fp16: bool = False,
    cache_dir: str | Path | None = None,
    profile_size: tuple[int, int] | None = None,
    device_id: int = 0,
):
    """ONNX Runtime session on the named provider (cpu | cuda | tensorrt), for a file or a serialised model.

    A provider missing from this onnxruntime build raises `ProviderUnavailableError` (say which
    ones exist) rather than silently running on the CPU. ``threads``: intra-op threads
    (None = ORT's default, the physical cores). ``optimization``: disable | basic | extended | all.
    ``fp16``, ``cache_dir``, ``profile_size`` (network H, W), ``device_id``: the GPU options of
    `provider_options` (TensorRT: engine cache under ``cache_dir``, created if missing).
    """
    import onnxruntime as ort  # optional at import time: the metadata and frame helpers do not need it

    key = provider.lower()
    if key not in PROVIDERS:
        raise ValueError(f"provider must be one of {sorted(PROVIDERS)}, got {provider!r}")
    wanted = PROVIDERS[key]
    available = ort.get_available_providers()
    if wanted[0] not in available:
        raise ProviderUnavailableError(
            f"execution provider {provider!r} ({wanted[0]}) is not available in this onnxruntime "
            f"{ort.__version__} build; available: {', '.join(available)}. {_PROVIDER_HINTS.get(key, '')}".strip()
        )
    levels = {
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }
    if optimization not in levels:
        raise ValueError(f"optimization must be one of {sorted(levels)}, got {optimization!r}")
    opts = ort.SessionOptions()
    opts.graph_optimization_level = levels[optimization]
    opts.log_severity_level = 3
    if threads:
        opts.intra_op_num_threads = int(threads)
    name, shape = profile_shape(path, profile_size) if key == "tensorrt" and profile_size else (None, None)
    if key == "tensorrt" and cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    options = provider_options(
        key, input_name=name, input_shape=shape, fp16=fp16, cache_dir=cache_dir, device_id=device_id
    )
    chosen = [(p, o) for p, o in zip(wanted, options) if p in available]
    model = path if isinstance(path, bytes) else str(path)
    return ort.InferenceSession(
        model,
        sess_options=opts,
        providers=[p for p, _ in chosen],
        provider_options=[o for _, o in chosen],
    )


#: Ops of `depthnet.inference.FramePreprocess` in an exported graph (BHWC BGR uint8 -> BCHW RGB float).
_PREPROCESS_OPS = {"Unsqueeze", "Transpose", "Slice", "Gather", "Cast", "Mul", "Add", "Reshape", "Identity"}


def network_part(proto, static_size: tuple[int, int] | None = None):
    """The graph of a frame-input model past its embedded pre-processing, or None.

    The embedded `FramePreprocess` is a chain from the uint8 ``(H, W, 3)`` frame input to its
    normalising ``Add``; besides it, the graph may read only the frame's shape (the in-graph
    resize and ``torch.export``'s symbolic sizes), which is rewritten to read the same numbers
    off the new input. The returned ModelProto takes that ``Add``'s tensor as a float32
    ``(1, 3, H, W)`` RGB input (what `depthnet.runtime.frames.normalized_nchw` computes), so a
    frame that has to be resized on the host is resized after normalisation, in float, like
    every other backend, instead of being re-quantised to 8 bits. None when the graph is not of
    that form.
    """
    import onnx  # a dependency of the deployment install; only needed for this rewrite
    from onnx import helper

    graph = proto.graph
    consumers = defaultdict(list)
    for node in graph.node:
        for name in node.input:
            consumers[name].append(node)
    source = graph.input[0].name
    shapes = [n for n in consumers[source] if n.op_type == "Shape"]
    tensor, chain, seen_mul = source, [], False
    for _ in range(len(_PREPROCESS_OPS) + 4):
        users = [n for n in consumers[tensor] if tensor != source or n.op_type != "Shape"]
        if len(users) != 1 or users[0].op_type not in _PREPROCESS_OPS:
            return None
        node = users[0]
        chain.append(node)
        tensor = node.output[0]
        seen_mul = seen_mul or node.op_type == "Mul"
        if node.op_type == "Add" and seen_mul:
            break
    else:
        return None
    dropped = {id(n) for n in chain + shapes}
    nodes, initializers = [], list(graph.initializer)
    for node in graph.node:
        if id(node) in dropped and node.op_type == "Shape" and node.input[0] == source:
            # Shape(frame)[start:end] of (H, W, 3) = Shape(input)[[2, 3, 1][start:end]] of (1, 3, H, W)
            attrs = {a.name: a.i for a in node.attribute}
            axes = [2, 3, 1][attrs.get("start", 0) : attrs.get("end", 3)]
            index = f"{node.output[0]}__nchw_axes"
            initializers.append(helper.make_tensor(index, onnx.TensorProto.INT64, [len(axes)], axes))
            nodes.append(helper.make_node("Shape", [tensor], [f"{node.output[0]}__nchw"]))
            nodes.append(
                helper.make_node("Gather", [f"{node.output[0]}__nchw", index], list(node.output), axis=0)
            )
        elif id(node) not in dropped:
            nodes.append(node)
    if any(source in n.input for n in nodes):
        return None
    nodes = _live_nodes(nodes, {o.name for o in graph.output})
    h, w = static_size if static_size is not None else ("height", "width")
    new_input = helper.make_tensor_value_info(tensor, onnx.TensorProto.FLOAT, [1, 3, h, w])
    part = helper.make_graph(nodes, f"{graph.name}_network", [new_input], list(graph.output), initializers)
    model = helper.make_model(part, opset_imports=list(proto.opset_import))
    model.ir_version = proto.ir_version
    return model


def _live_nodes(nodes: list, outputs: set[str]) -> list:
    """`nodes` less those whose outputs nothing reads (the pre-processing's constants)."""
    needed, keep = set(outputs), []
    for node in reversed(nodes):
        if any(o in needed for o in node.output):
            keep.append(node)
            needed.update(node.input)
    return keep[::-1]


class OnnxDepthModel(ExportedModelSizing):
    """An exported depthnet model in ONNX Runtime, driven by its metadata.

    `predict(frame_bgr)` takes one OpenCV BGR uint8 HxWx3 frame of any size and returns the HxW
    raw depth in metres: for a model whose graph applies the correction
    (``correction_embedded=true``) it is undone, D = (D_c - c_o) / c_s, so the runner corrects
    the read-out distances once, like for every other model. Frames the model cannot take
    as they are (sides not multiples of 32 without in-graph resizing, or another size than a
    static input) are resized bilinearly and the depth resized back.

    The resize rule is the one of `depthnet.inference.network_input`: normalise, then resize
    the float input. A frame-input model (embedded pre-processing) that cannot take a frame's
    size is therefore run past its pre-processing (`network_part`) on the host-normalised,
    host-resized input; resizing the uint8 frame instead would re-quantise it to 8 bits, which
    moves a trained network's depth by centimetres. Only a graph whose network part cannot be
    cut off falls back to resizing the uint8 frame, with a warning.

    On ``provider="tensorrt"`` the engine is built for one frame size, ``profile_size`` (default
    480x640, the drone camera's; rounded to the size rule), which then acts as a static input
    size, ``fp16`` builds fp16 engines, and the engines are cached in ``cache_dir`` (default
    `trt_cache_dir`). See `provider_options`.
    """

    def __init__(
        self,
        path: str | Path,
        provider: str = "cpu",
        *,
        threads: int | None = None,
        optimization: str = "all",
        fp16: bool = False,
        cache_dir: str | Path | None = None,
        profile_size: tuple[int, int] | None = (NYU_HEIGHT, NYU_WIDTH),
    ):
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ONNX model not found: {path}")
        self.path = path
        self._session_args = {"provider": provider, "threads": threads, "optimization": optimization}
        self._network = None  # (session, input name) of `network_part`, built on first need; False: none
        trt = provider.lower() == "tensorrt"
        profile = network_size(*profile_size, SIZE_MULTIPLE) if trt and profile_size else None
        try:
            self.session = make_session(
                path,
                provider,
                threads=threads,
                optimization=optimization,
                fp16=fp16,
                cache_dir=(cache_dir or trt_cache_dir(path)) if trt else None,
                profile_size=profile,
            )
        except (ProviderUnavailableError, ValueError):
            raise
        except Exception as e:  # onnxruntime's InvalidProtobuf / Fail: a truncated or non-ONNX file
            raise ModelInputError(f"{path}: cannot load as an ONNX model ({type(e).__name__}: {e})") from e
        props = self.session.get_modelmeta().custom_metadata_map
        self.meta = DeployMetadata.from_props(props, source=str(path))
        inputs = self.session.get_inputs()
        if len(inputs) != 1:
            raise ModelInputError(f"{path}: expected one input, the model has {len(inputs)}")
        inp = inputs[0]
        self.input_name = inp.name
        expected = {"uint8": ("tensor(uint8)", 3), "float32": ("tensor(float)", 4)}[self.meta.input_dtype]
        if (inp.type, len(inp.shape)) != expected:
            raise ModelInputError(
                f"{path}: metadata promises a {self.meta.input_dtype} {self.meta.input_layout} input "
                f"but the graph input {inp.name!r} is {inp.type} of rank {len(inp.shape)}"
            )
        spatial = inp.shape[0:2] if self.meta.embedded_preprocessing else inp.shape[2:4]
        channels = inp.shape[2] if self.meta.embedded_preprocessing else inp.shape[1]
        if isinstance(channels, int) and channels != 3:
            raise ModelInputError(f"{path}: input {inp.name!r} has {channels} channels, expected 3")
        # a static (int) spatial size is the only size the model takes
        self.static_size = tuple(spatial) if all(isinstance(d, int) for d in spatial) else None
        self.batch_dim = None if self.meta.embedded_preprocessing else inp.shape[0]
        if profile is not None:  # a TensorRT engine built for one size takes only that size
            self.static_size = profile
        self.providers = self.session.get_providers()
        self._affine = bgr_affine(self.meta.input_mean, self.meta.input_std)

    def prepare(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """The model input for one frame (and the size it was resized to): uint8 HxWx3 for the
        graph itself when it normalises and takes the frame's size, else the float32 normalised
        NCHW input (of the graph, or of its `network_part` for frame-input models)."""
        check_frame(frame_bgr)
        size = self.model_size(*frame_bgr.shape[:2])
        if not self.meta.embedded_preprocessing:
            return normalized_nchw(frame_bgr, self._affine, size), size
        if size == tuple(frame_bgr.shape[:2]):  # the graph normalises: the frame goes in as it is
            return np.ascontiguousarray(frame_bgr), size
        if self._network_session() is not None:
            return normalized_nchw(frame_bgr, self._affine, size), size
        return np.ascontiguousarray(resize_bilinear(frame_bgr, size)), size

    def run(self, model_input: np.ndarray) -> np.ndarray:
        """The graph on a prepared input (its `network_part` for a float input to a frame model)."""
        if self.meta.embedded_preprocessing and model_input.dtype == np.float32:
            session, name = self._network_session()
            return session.run(None, {name: model_input})[0]
        return self.session.run(None, {self.input_name: model_input})[0]

    def predict(self, frame_bgr: np.ndarray) -> np.ndarray:
        """HxW float32 raw depth (metres) for one BGR uint8 frame."""
        x, _ = self.prepare(frame_bgr)
        return self._raw(depth_at(self.run(x)[0, 0], frame_bgr.shape[:2]))

    def _raw(self, depth: np.ndarray) -> np.ndarray:
        """The network's depth from the graph's output (D_c = c_o + c_s * D undone where applied)."""
        if self.meta.correction_in_graph:  # the graph output is c_o + c_s * D
            c = self.meta.correction
            depth = ((depth - np.float32(c.c_o)) / np.float32(c.c_s)).astype(np.float32, copy=False)
        return depth

    def predict_batch(self, frames_bgr) -> list[np.ndarray]:
        """`predict` for each frame; frames of one size go through the graph as one batch when
        its input has a free batch axis (float NCHW graphs)."""
        frames_bgr = list(frames_bgr)
        batched = not self.meta.embedded_preprocessing and not isinstance(self.batch_dim, int)
        if not batched:
            return [self.predict(f) for f in frames_bgr]
        out: list[np.ndarray | None] = [None] * len(frames_bgr)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, f in enumerate(frames_bgr):
            check_frame(f)
            groups.setdefault(tuple(f.shape[:2]), []).append(i)
        for size, idx in groups.items():
            x = np.concatenate([self.prepare(frames_bgr[i])[0] for i in idx])
            for i, d in zip(idx, self.run(x)[:, 0]):
                out[i] = self._raw(depth_at(d, size))
        return out

    def _network_session(self):
        """(session, input name) of this frame model's `network_part`, or None (warned once)."""
        if self._network is None:
            self._network = self._build_network_session() or False
        return self._network or None

    def _build_network_session(self):
        try:
            import onnx  # the [export] extra: reading the graph to cut it
        except ImportError:
            reason = "the onnx package (pip install 'depthnet[export]') is not installed to cut it"
        else:
            part = network_part(onnx.load(str(self.path)), self.static_size)
            if part is not None:
                session = make_session(part.SerializeToString(), **self._session_args)
                name = session.get_inputs()[0].name
                # the cut must compute what the whole graph computes, on a size the graph takes
                size = self.model_size(64, 64)
                frame = ramp_frame(size)
                whole = self.session.run(None, {self.input_name: frame})[0]
                cut = session.run(None, {name: normalized_nchw(frame, self._affine, size)})[0]
                if network_part_agrees(whole, cut, self.meta.precision):
                    return session, name
            reason = "its network part cannot be run alone"
        log.warning(UINT8_RESIZE_WARNING, self.path, reason)
        return None
