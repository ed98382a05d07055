"""One vocabulary of numeric precisions for training, PyTorch inference and exported models.

Each name says once where it can be used. ``fp32`` is the reference everywhere; training
accepts ``32`` as a synonym of ``fp32`` (Lightning's spelling).
Torch-free: the dtype is named, the torch runtime maps it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Precision:
    name: str
    dtype: str | None  # torch dtype name of weights/activations (None: integer quantisation)
    training: bool  # trainer.precision: autocast dtype of a mixed-precision step
    torch_inference: bool  # the PyTorch runtime (weights and activations cast)
    onnx_variant: bool  # an exported ONNX variant (export `precisions=`)
    description: str


PRECISIONS: dict[str, Precision] = {
    "fp32": Precision("fp32", "float32", True, True, False, "float32 reference"),
    "bf16": Precision("bf16", "bfloat16", True, True, False, "bfloat16 (AMX / tensor cores)"),
    "fp16": Precision("fp16", "float16", True, False, True, "float16 (GPU; ONNX variant with fp32 IO)"),
    "int8_dynamic": Precision(
        "int8_dynamic", None, False, False, True, "ONNX Runtime dynamic int8 (MatMul/Gemm weights)"
    ),
    "int8_static": Precision(
        "int8_static", None, False, False, True, "ONNX Runtime static int8 (calibrated activations)"
    ),
}

_SYNONYMS = {"32": "fp32", "float32": "fp32", "bfloat16": "bf16", "16": "fp16", "float16": "fp16"}

_USES = {"training": "training", "torch_inference": "PyTorch inference", "onnx_variant": "ONNX variants"}


def names(use: str) -> list[str]:
    """The precision names valid for `use` ('training', 'torch_inference' or 'onnx_variant')."""
    if use not in _USES:
        raise ValueError(f"unknown precision use {use!r}; expected one of {list(_USES)}")
    return [p.name for p in PRECISIONS.values() if getattr(p, use)]


def get_precision(name, use: str | None = None, *, key: str = "precision") -> Precision:
    """Look `name` up (synonyms allowed); with `use`, also check it applies there.

    Raises ValueError naming `key` and the valid choices.
    """
    canonical = _SYNONYMS.get(str(name), str(name))
    p = PRECISIONS.get(canonical)
    if p is None:
        raise ValueError(f"{key}: unknown precision {name!r}; expected one of {list(PRECISIONS)}")
    if use is not None and p.name not in names(use):
        raise ValueError(f"{key}: {name!r} is not available for {_USES[use]}; expected one of {names(use)}")
    return p
