"""The one loader: a model file, a saved model folder or a network -> a runtime backend.

Three backends behind one interface (``predict(frame_bgr)``, ``predict_batch``, ``meta``,
``path``, ``providers``): ONNX Runtime (`OnnxDepthModel`), OpenVINO
(`depthnet.runtime.openvino_runtime.OpenVinoDepthModel`, the ``[openvino]`` extra) and PyTorch
(`depthnet.runtime.torch_runtime.TorchDepthModel`). `open_model` is what `depthnet.load` wraps in
its `DepthEstimator` and what the ground station, the simulator and the benchmarks run.
Torch-free for exported models: torch is imported only when a checkpoint, a folder or a network
is loaded, openvino only when the OpenVINO backend is asked for (or ``auto`` looks whether it is
installed).

``backend="auto"`` / ``precision="auto"`` (the defaults) pick both from the CPU's features
(`depthnet.runtime.auto.resolve`); the model returned carries the choice in ``model.choice`` (a
`depthnet.runtime.auto.Resolved`, its ``line()`` the start-up line; None when nothing was
``auto``). On a GPU device ``auto`` keeps the file's backend and fp32: the choice is the CPU's.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from depthnet.errors import ModelInputError
from depthnet.precision import get_precision
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.runtime.openvino_runtime import DEFAULT_STATIC_SIZE

BACKENDS = ("onnxruntime", "openvino", "torch")
CHOICES = ("auto", *BACKENDS)
ONNX_DEVICES = ("cpu", "cuda", "tensorrt")

__all__ = ["BACKENDS", "CHOICES", "default_backend", "open_model"]


def default_backend(path: str | Path) -> str:
    """``.onnx`` -> onnxruntime, ``.xml`` (OpenVINO IR, e.g. an NNCF int8 variant) -> openvino, else torch."""
    suffix = Path(path).suffix.lower()
    return {".onnx": "onnxruntime", ".xml": "openvino"}.get(suffix, "torch")


def open_model(
    model: Any,
    *,
    device: str = "cpu",
    backend: str | None = "auto",
    precision: str | None = "auto",
    threads: int | None = None,
    shape: str = "static",
    size: tuple[int, int] | None = DEFAULT_STATIC_SIZE,
    cache_dir: str | Path | None = None,
    where: str = "precision",
):
    """The backend that runs ``model``.

    Args:
        model: an ``.onnx`` file, an OpenVINO IR ``.xml``, a saved model folder (``config.json``
            + ``model.safetensors``, read by ``depthnet.from_pretrained``), any other path as a
            depthnet checkpoint, or a depthnet ``nn.Module``.
        device: ``cpu``; ``cuda`` / ``cuda:N`` (PyTorch, ONNX Runtime's CUDA provider) or
            ``tensorrt`` (ONNX Runtime). OpenVINO runs on the CPU.
        backend: ``auto``, None (by the file: `default_backend`), ``onnxruntime``, ``openvino``
            or ``torch``.
        precision: ``auto``; fp32 | bf16 for PyTorch and OpenVINO (the inference hint); for ONNX
            Runtime fp32 (the file itself) or an exported variant (fp16, int8_dynamic,
            int8_static: ``<stem>.<precision>.onnx`` beside it). An explicit precision this CPU
            only emulates warns once, naming the missing feature.
        threads: CPU threads of the backend (None: its default).
        shape: OpenVINO: ``static`` (compiled for ``size``; None: the first frame's size) or
            ``dynamic`` (every frame at its own size).
        size: OpenVINO's static (H, W).
        cache_dir: OpenVINO's compiled-model cache (None: next to the model).
        where: the name of the precision setting in warnings and errors (``--precision``,
            ``depthnet.load``).

    Returns:
        The backend, with ``choice`` set (see the module docstring).

    Raises:
        ValueError (`depthnet.errors.ModelInputError` for a model the backend cannot run) naming
        the file; FileNotFoundError for a missing model or variant.
    """
    if backend not in (None, *CHOICES):
        raise ValueError(f"backend must be one of {CHOICES} (or None: by the file), got {backend!r}")
    model, backend, precision, choice = _resolve(model, device, backend, precision, where)
    opened = _open(model, str(device).lower(), backend, precision, threads, shape, size, cache_dir, where)
    opened.choice = choice
    return opened


def _is_network(model: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(model, torch.nn.Module)


def _resolve(model, device, backend, precision, where):
    """``auto`` resolved on the CPU (`depthnet.runtime.auto.resolve`); on a GPU, the file's
    backend and fp32. Returns (model, backend, precision, the `Resolved` or None): the model is
    an int8 variant's file where int8 was chosen."""
    from depthnet.runtime.auto import resolve
    from depthnet.runtime.cpu import detect, warn_emulated

    on_cpu = str(device).lower() == "cpu"
    if not on_cpu or "auto" not in (backend, precision):
        if on_cpu and precision not in (None, "auto"):
            warn_emulated(detect(), str(precision), where)
        return (
            model,
            (None if backend == "auto" else backend),
            (None if precision == "auto" else precision),
            None,
        )
    if _is_network(model) or Path(model).is_dir():
        c = resolve("model.pt", backend if backend != "auto" else "torch", precision, where=where)
        return model, (None if backend == "auto" else backend), c.hint, c
    c = resolve(model, backend, precision, where=where)
    if c.precision == "int8":  # the variant's file runs: ORT's precision is the file's, OpenVINO's the hint
        return c.path, c.backend, (c.hint if c.backend == "openvino" else None), c
    return model, c.backend, (None if c.backend == "onnxruntime" and c.auto_precision else c.precision), c


def _open(model, device, backend, precision, threads, shape, size, cache_dir, where):
    if _is_network(model):
        if backend not in (None, "torch"):
            raise ModelInputError(f"a network runs on the torch backend, not {backend!r}")
        return _torch(model, device, precision, threads)
    path = Path(model)
    exported = path.suffix.lower() in (".onnx", ".xml")
    backend = backend or ("torch" if path.is_dir() else default_backend(path))
    if backend == "openvino":
        if not exported:
            raise ModelInputError(
                f"{path}: the openvino backend runs exported models (.onnx or OpenVINO IR .xml)"
            )
        if device != "cpu":
            raise ValueError(f"{path}: device {device!r}: the openvino backend runs on the CPU")
        if not path.is_file():
            raise FileNotFoundError(f"model not found: {path}")
        from depthnet.runtime.openvino_runtime import OpenVinoDepthModel  # the [openvino] extra

        return OpenVinoDepthModel(
            path, precision or "fp32", cache_dir=cache_dir, shape=shape, threads=threads, size=size
        )
    if backend == "onnxruntime":
        if path.suffix.lower() != ".onnx":
            raise ModelInputError(
                f"{path}: the onnxruntime backend runs .onnx files (an .xml IR runs on the openvino backend)"
            )
        variant = _onnx_variant(path, precision, where)
        if not variant.is_file():
            raise FileNotFoundError(f"ONNX model not found: {variant}")
        return OnnxDepthModel(variant, _onnx_device(device, path), threads=threads)
    if exported:
        raise ModelInputError(f"{path}: the torch backend runs depthnet checkpoints, not exported models")
    if path.is_dir():
        from depthnet.models import pretrained  # imports torch: folders only

        opened = _torch(pretrained.from_pretrained(path), device, precision, threads)
        opened.path = path
        return opened
    if not (device in ("cpu", "cuda") or device.startswith("cuda:")):
        raise ValueError(
            f"{path}: device {device!r} is for ONNX models; a PyTorch checkpoint runs on cpu or cuda"
        )
    return _torch(path, device, precision, threads)


def _torch(model, device: str, precision: str | None, threads: int | None):
    from depthnet.runtime.torch_runtime import TorchDepthModel  # imports torch: checkpoints only

    return TorchDepthModel(model, precision or "fp32", device=device, threads=threads)


def _onnx_device(device: str, path: Path) -> str:
    """ONNX Runtime's execution provider of ``device`` (``cuda:0`` is ``cuda``)."""
    key = "cuda" if device == "cuda:0" else device
    if key not in ONNX_DEVICES:
        raise ValueError(
            f"{path}: device {device!r}: an ONNX model runs on cpu, cuda or tensorrt "
            "(pick the GPU with CUDA_VISIBLE_DEVICES)"
        )
    return key


def _onnx_variant(path: Path, precision: str | None, where: str) -> Path:
    """The file of an exported precision: ``model.onnx`` itself for fp32, ``model.<precision>.onnx`` else."""
    if precision is None or get_precision(precision, key=where).name == "fp32":
        return path
    try:
        name = get_precision(precision, "onnx_variant", key=where).name
    except ValueError as e:
        raise ValueError(
            f"{path}: {e}; an ONNX Runtime model's precision is chosen at export "
            "(precisions=[fp16,int8_dynamic,...]), bf16 runs on the openvino or torch backend"
        ) from None
    variant = path.with_name(f"{path.stem}.{name}{path.suffix}")
    if not variant.is_file():
        raise FileNotFoundError(
            f"{variant}: no {name} variant next to {path.name}; export it with precisions=[{name}]"
        )
    return variant
