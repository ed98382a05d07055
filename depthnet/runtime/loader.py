"""One loader for what the ground station and the benchmarks run: an exported model or a checkpoint.

Three backends behind one interface (``predict(frame_bgr)``, ``meta``, ``path``, ``providers``):
ONNX Runtime (`OnnxDepthModel`), OpenVINO (`depthnet.runtime.openvino_runtime.OpenVinoDepthModel`,
the ``[openvino]`` extra) and PyTorch (`depthnet.runtime.torch_runtime.TorchDepthModel`).
Torch-free for exported models: torch is imported only when a checkpoint is loaded, openvino
only when the OpenVINO backend is asked for (or ``auto`` looks whether it is installed).

``backend="auto"`` / ``precision="auto"`` (the command lines' defaults) pick both from the CPU's
features (`depthnet.runtime.auto.resolve`); the model returned carries the choice in
``model.choice`` (a `depthnet.runtime.auto.Resolved`: its ``line()`` is the start-up line).
"""

from __future__ import annotations

from pathlib import Path

from depthnet.precision import get_precision
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.runtime.openvino_runtime import DEFAULT_STATIC_SIZE, OpenVinoDepthModel

BACKENDS = ("onnxruntime", "openvino", "torch")
CHOICES = ("auto", *BACKENDS)


def default_backend(path: str | Path) -> str:
    """``.onnx`` -> onnxruntime, ``.xml`` (OpenVINO IR, e.g. an NNCF int8 variant) -> openvino, else torch."""
    suffix = Path(path).suffix.lower()
    return {".onnx": "onnxruntime", ".xml": "openvino"}.get(suffix, "torch")


def load_deploy_model(
    path: str | Path,
    *,
    provider: str = "cpu",
    threads: int | None = None,
    precision: str | None = None,
    backend: str | None = None,
    cache_dir: str | Path | None = None,
    shape: str = "static",
    size: tuple[int, int] | None = DEFAULT_STATIC_SIZE,
):
    """The model at `path` on `backend` (None: `default_backend`).

    ``onnxruntime``: an ``.onnx`` file; its precision was fixed at export, ``provider`` is the
    execution provider (cpu | cuda | tensorrt). ``openvino``: an ``.onnx`` file or an OpenVINO IR
    ``.xml``; ``precision`` is the inference precision (fp32 | bf16, default fp32), ``shape``
    static (compiled for ``size``, default 480x640; None: the first frame's size) or dynamic,
    ``cache_dir`` the compiled-model cache (default: next to the model); CPU only. ``torch``: a
    depthnet checkpoint; ``precision`` a PyTorch inference precision of `depthnet.precision`
    (fp32 | bf16), ``provider`` the device (cpu | cuda). ``auto`` for either: see the module
    docstring (on a GPU provider, ``auto`` keeps the file's backend and fp32: the choice is the CPU's).
    """
    path = Path(path)
    choice = None
    if "auto" in (backend, precision):
        from depthnet.runtime.auto import resolve

        if provider != "cpu":
            backend = None if backend == "auto" else backend
            precision = None if precision == "auto" else precision
        else:
            choice = resolve(path, backend, precision, where="--precision")
            backend, path = choice.backend, choice.path
            precision = None if choice.backend == "onnxruntime" else choice.hint
    model = _load(path, provider, threads, precision, backend, cache_dir, shape, size)
    model.choice = choice
    return model


def _load(path, provider, threads, precision, backend, cache_dir, shape, size):
    backend = backend or default_backend(path)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    exported = path.suffix.lower() in (".onnx", ".xml")
    if backend == "onnxruntime":
        if path.suffix.lower() != ".onnx":
            raise ValueError(
                f"{path}: the onnxruntime backend runs .onnx files (an .xml IR runs on --backend openvino)"
            )
        if precision and get_precision(precision, key="--precision").name != "fp32":
            raise ValueError(
                f"{path}: --precision {precision} applies to PyTorch checkpoints and OpenVINO; an ONNX "
                "Runtime model's precision is chosen at export (precisions=[fp16,int8_dynamic,...])"
            )
        return OnnxDepthModel(path, provider, threads=threads)
    if backend == "openvino":
        if not exported:
            raise ValueError(f"{path}: the openvino backend runs exported models (.onnx or OpenVINO IR .xml)")
        if provider != "cpu":
            raise ValueError(
                f"{path}: provider {provider!r} is ONNX Runtime's; the openvino backend runs on the CPU"
            )
        return OpenVinoDepthModel(
            path, precision or "fp32", cache_dir=cache_dir, shape=shape, threads=threads
        )
    if exported:
        raise ValueError(f"{path}: the torch backend runs depthnet checkpoints, not exported models")
    if provider not in ("cpu", "cuda"):
        raise ValueError(
            f"{path}: provider {provider!r} is for ONNX models; a PyTorch checkpoint runs on cpu or cuda"
        )
    from depthnet.runtime.torch_runtime import TorchDepthModel  # imports torch: checkpoints only

    return TorchDepthModel(path, precision or "fp32", device=provider, threads=threads)
