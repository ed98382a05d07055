"""``backend="auto"`` and ``precision="auto"`` for one model file: `resolve` (torch-free).

`depthnet.runtime.cpu.choose` decides from the CPU's report; this module supplies the rest of
what it needs for a file: the model's kind (checkpoint, ONNX, OpenVINO IR), the runtimes
installed, and the int8 variants next to the model whose error was measured. An int8 variant
counts only with its error record, ``<variant stem>.error.json`` beside it (``{"abs_rel":
0.004, ...}``, a fraction against the fp32 model, written by `write_error_record`: ``depthnet
quantize`` writes one for each NNCF variant, ``depthnet export`` for ``int8_static``), and only
within `INT8_MAX_ABS_REL`.

Variants looked for, next to ``model.onnx``, in this order per runtime: ``model.int8_nncf.xml``
(NNCF post-training), then ``model.int8_nncf_acc.xml`` (NNCF accuracy-aware: the layers that
cost accuracy stay floating point) for OpenVINO; ``model.int8_static.onnx`` (static QDQ) for
ONNX Runtime. The first one measured within the bound runs: the plain variant quantises more
layers, so where both are within 1 % it is the faster one.

A record may also hold the variant's speed, timed when it was made (``"speed": {"cpu_class",
"int8_ms", "float_ms", "float"}``: the variant against the float path `auto` would run instead,
on that machine). A variant measured less than `INT8_MIN_GAIN` times faster than that float path
on a CPU of the same class as this one does not run, and the reason says so: int8 without fast
8-bit kernels (ONNX Runtime's QDQ convolutions on some CPUs, for one) can be slower than float,
and an int8 variant that keeps its costly layers in float (the accuracy-aware one) can gain
nothing; it gives up accuracy, so it has to gain more than one record's timing noise.

A record names the fp32 model it was measured against (``"model_sha256"``, the file's SHA-256):
a variant left beside a model exported again (a retrained checkpoint) does not count, and the
start-up line says so; a record without it counts.

A record also says where its error was measured (``"measured_on": {"cpu_class", "int8_dot"}``,
`measured_on`) and, for an NNCF variant, its ``overflow_fix``. An x86 CPU without int8 dot
products (AVX2, AVX-512 without VNNI) sums pairs of 8-bit products in 16 bits, which saturate
on full-range weights: an NNCF variant quantised without NNCF's overflow fix on all layers and
measured where int8 dot products sum exactly loses more there (docs/benchmarks.md: the trained
quickstart depthnet_b0's accuracy-aware variant, 0.45 % abs rel with VNNI, 1.97 % on AVX2
kernels), so its record does not count on such a CPU (`not_measured_here`). ONNX Runtime's
static QDQ variant measured the same on both (1.42 % and 1.41 %): its record counts everywhere.
"""

from __future__ import annotations

import functools
import importlib.util
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthnet.runtime.contract import file_sha256
from depthnet.runtime.cpu import AUTO, CpuFeatures, choose, detect, warn_emulated

INT8_MAX_ABS_REL = 0.01  # 1 % abs rel against fp32
INT8_MIN_GAIN = 1.05  # float ms / int8 ms: int8 runs where it was measured at least 5 % faster
INT8_VARIANTS = {  # runtime -> its int8 variants (name, suffix), in the order they are preferred
    "openvino": (("int8_nncf", ".xml"), ("int8_nncf_acc", ".xml")),
    "onnxruntime": (("int8_static", ".onnx"),),
}


def model_kind(path: str | Path) -> str:
    """checkpoint (a file PyTorch loads, or a saved model folder) | onnx | openvino_ir."""
    path = Path(path)
    return {".onnx": "onnx", ".xml": "openvino_ir"}.get(path.suffix.lower(), "checkpoint")


def installed_backends() -> set[str]:
    """The runtimes importable here: onnxruntime (a base dependency), openvino, torch."""
    return {"onnxruntime"} | {m for m in ("openvino", "torch") if importlib.util.find_spec(m) is not None}


def variant_path(onnx_path: str | Path, backend: str, name: str | None = None) -> Path:
    """``model.onnx`` -> the int8 variant file of `backend` (its first: ``model.int8_nncf.xml``
    | ``model.int8_static.onnx``), or the one called `name` (``int8_nncf_acc``)."""
    onnx_path = Path(onnx_path)
    variants = dict(INT8_VARIANTS[backend])
    name = name or next(iter(variants))
    if name not in variants:
        raise ValueError(f"{backend} has no int8 variant {name!r}; expected one of {list(variants)}")
    return onnx_path.with_name(f"{onnx_path.stem}.{name}{variants[name]}")


def error_record_path(variant: str | Path) -> Path:
    variant = Path(variant)
    return variant.with_name(f"{variant.stem}.error.json")


def write_error_record(variant: str | Path, errors: dict[str, Any], **extra: Any) -> Path:
    """Write the measured error of an int8 variant (``abs_rel`` required) next to it."""
    if "abs_rel" not in errors:
        raise ValueError("an error record needs abs_rel")
    path = error_record_path(variant)
    path.write_text(json.dumps({**{k: v for k, v in errors.items()}, **extra}, indent=2, default=str))
    return path


def other_model(record: dict[str, Any], onnx_path: str | Path, sha256: Callable[[], str]) -> str | None:
    """Why a variant's record is not about the model at `onnx_path`: it names another fp32 file
    (``model_sha256``; `sha256` gives that file's, hashed once per lookup), e.g. the model was
    exported again since; else None."""
    recorded = record.get("model_sha256")
    if not isinstance(recorded, str) or recorded == sha256():
        return None
    return f"made from another {Path(onnx_path).name} (exported again since): quantise it again"


def measured_on(features: CpuFeatures | None = None) -> dict[str, Any]:
    """The ``measured_on`` entry of an error record: this CPU's class and int8 dot-product
    feature (None: none), which decide whether the error holds on another CPU (`not_measured_here`)."""
    features = features or detect()
    return {"cpu_class": features.class_label, "int8_dot": features.int8_dot}


def not_measured_here(record: dict[str, Any], features: CpuFeatures | None) -> str | None:
    """Why a variant's measured error does not hold on this CPU: an NNCF variant without the
    overflow fix on all layers, measured on a CPU with int8 dot products, and this one an x86
    CPU without them (its 16-bit sums saturate); else None (a record that does not say where it
    was measured counts)."""
    where = record.get("measured_on")
    if features is None or features.int8_dot or features.is_arm or not isinstance(where, dict):
        return None
    if not where.get("int8_dot") or not str(record.get("precision", "")).startswith("int8_nncf"):
        return None
    if record.get("overflow_fix") == "enable":
        return None
    return (
        f"its error was measured with {where['int8_dot']} int8 dot products; this CPU has none, and its "
        "16-bit sums saturate on full-range weights (quantise with --overflow-fix enable, or on this CPU)"
    )


def speed_record(cpu_class: str, int8_ms: float, float_ms: float, float_path: str) -> dict[str, Any]:
    """The ``speed`` entry of an error record: the variant's and the float path's median ms on a
    CPU of class `cpu_class` (`CpuFeatures.class_label`); `float_path` names the float path."""
    return {
        "cpu_class": cpu_class,
        "int8_ms": float(int8_ms),
        "float_ms": float(float_ms),
        "float": float_path,
    }


def not_fast_enough(record: dict[str, Any], cpu_class: str | None) -> str | None:
    """Why a variant does not run on this CPU class although its error is within the bound: its
    record's speed was measured on this class and is less than `INT8_MIN_GAIN` times float's;
    else None."""
    speed = record.get("speed")
    if cpu_class is None or not isinstance(speed, dict) or speed.get("cpu_class") != cpu_class:
        return None
    try:
        int8_ms, float_ms = float(speed["int8_ms"]), float(speed["float_ms"])
    except (KeyError, TypeError, ValueError):
        return None
    if int8_ms * INT8_MIN_GAIN <= float_ms:
        return None
    other = speed.get("float", "float")
    if int8_ms >= float_ms:
        return f"measured no faster than {other} on this CPU class ({int8_ms:.1f} vs {float_ms:.1f} ms)"
    return (
        f"measured only {float_ms / int8_ms:.2f}x faster than {other} on this CPU class ({int8_ms:.1f} vs "
        f"{float_ms:.1f} ms; int8 runs from {INT8_MIN_GAIN:.2f}x)"
    )


def measured_int8_files(
    onnx_path: str | Path, features: CpuFeatures | None = None, notes: list[str] | None = None
) -> dict[str, tuple[Path, float]]:
    """Backend -> (file, abs rel) of the first int8 variant beside `onnx_path` (in the order of
    `INT8_VARIANTS`) whose error was measured and is within `INT8_MAX_ABS_REL`; a variant
    without a readable record is not counted, nor one over the bound, nor, given this CPU's
    `features`, one whose error does not hold on it (`not_measured_here`) or whose record says it
    was not fast enough on a CPU of its class (`not_fast_enough`); why a measured variant does
    not run goes to `notes`."""
    out = {}
    sha256 = functools.cache(lambda: file_sha256(onnx_path))  # one hash of the fp32 file however many records
    for backend, variants in INT8_VARIANTS.items():
        for name, _ in variants:
            variant = variant_path(onnx_path, backend, name)
            record = error_record_path(variant)
            if not (variant.is_file() and record.is_file()):
                continue
            try:
                data = json.loads(record.read_text())
                abs_rel = float(data["abs_rel"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if not 0 <= abs_rel <= INT8_MAX_ABS_REL:
                if notes is not None and abs_rel > INT8_MAX_ABS_REL:
                    notes.append(
                        f"{variant.name}: abs rel {100 * abs_rel:.2f} % vs fp32, over {100 * INT8_MAX_ABS_REL:g} %"
                    )
                continue
            cpu_class = features.class_label if features is not None else None
            why = (
                (
                    other_model(data, onnx_path, sha256)
                    or not_measured_here(data, features)
                    or not_fast_enough(data, cpu_class)
                )
                if isinstance(data, dict)
                else None
            )
            if why is not None:
                if notes is not None:
                    notes.append(f"{variant.name}: {why}")
                continue
            out[backend] = (variant, abs_rel)
            break
    return out


def measured_int8(onnx_path: str | Path) -> dict[str, float]:
    """Backend -> abs rel of the int8 variant `auto` would run beside `onnx_path` (see
    `measured_int8_files`)."""
    return {backend: abs_rel for backend, (_, abs_rel) in measured_int8_files(onnx_path).items()}


@dataclass
class Resolved:
    """What runs: ``backend``, ``precision`` (fp32 | bf16 | int8 | an ONNX Runtime variant),
    ``path`` (the file: an int8 variant's for int8), ``hint`` (OpenVINO's float precision, the
    PyTorch precision; fp32 for ONNX Runtime, whose precision is the file's), ``reason``, and
    which of the two were ``auto``."""

    backend: str
    precision: str
    path: Path
    hint: str
    reason: str
    auto_backend: bool
    auto_precision: bool

    def line(self) -> str:
        """The start-up line: ``backend=openvino (auto) precision=bf16 (auto): <reason>``."""
        b = f"backend={self.backend}{' (auto)' if self.auto_backend else ''}"
        p = f"precision={self.precision}{' (auto)' if self.auto_precision else ''}"
        return f"{b} {p}: {self.reason}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "precision": self.precision,
            "path": str(self.path),
            "auto_backend": self.auto_backend,
            "auto_precision": self.auto_precision,
            "reason": self.reason,
        }


def resolve(
    model_path: str | Path,
    backend: str | None = AUTO,
    precision: str | None = AUTO,
    *,
    features: CpuFeatures | None = None,
    installed: set[str] | None = None,
    where: str = "",
) -> Resolved:
    """The backend, precision and file that run `model_path`.

    ``auto`` (either or both): `depthnet.runtime.cpu.choose` on this CPU. None keeps the
    rule from before ``auto``: the backend by the file (``.onnx`` ONNX Runtime, ``.xml``
    OpenVINO, else PyTorch), fp32. An explicit precision the CPU only emulates warns once
    (`warn_emulated`; ``where`` names the flag or argument in the warning)."""
    path = Path(model_path)
    kind = model_kind(path)
    auto_b, auto_p = backend == AUTO, precision == AUTO
    if not (auto_b or auto_p):
        if precision is not None and features is None:
            features = detect()
        if precision is not None:
            warn_emulated(features, str(precision), where)
        b = backend or {"onnx": "onnxruntime", "openvino_ir": "openvino"}.get(kind, "torch")
        p = precision or "fp32"
        return Resolved(b, p, path, p, "as asked", False, False)
    features = features or detect()
    installed = installed_backends() if installed is None else set(installed)
    notes: list[str] = []
    files = measured_int8_files(path, features, notes) if kind == "onnx" else {}
    int8 = {b: abs_rel for b, (_, abs_rel) in files.items()}
    if auto_b and auto_p:
        c = choose(features, installed, kind, set(int8))
        b, p, reason = c
    elif auto_p:  # a backend was named
        b = backend or {"onnx": "onnxruntime", "openvino_ir": "openvino"}.get(kind, "torch")
        c = choose(features, {b}, kind, set(int8) & {b})
        p, reason = c.precision, c.reason
        if b == "onnxruntime" and p == "bf16":
            p, reason = "fp32", f"{features.class_label}: ONNX Runtime runs the file's precision (fp32)"
        reason = f"{reason} (backend {b} as asked)"
    else:  # a precision was named (or None: fp32)
        p = precision or "fp32"
        warn_emulated(features, p, where)
        if kind == "onnx":
            ort_only = p not in ("fp32", "bf16", "int8")
            if p == "int8":
                b = next(
                    (k for k in ("openvino", "onnxruntime") if k in int8 and k in installed), "onnxruntime"
                )
            else:
                b = "openvino" if "openvino" in installed and not ort_only else "onnxruntime"
        else:
            b = "openvino" if kind == "openvino_ir" else "torch"
        reason = f"{features.class_label}: {b} for precision {p} (as asked)"
    tail = "".join(f"; {n}" for n in notes)  # measured int8 variants that do not run here, and why
    if p == "int8" and kind == "onnx":
        variant = files[b][0] if b in files else variant_path(path, b)
        return Resolved(
            b,
            "int8",
            variant,
            features.float_precision if b == "openvino" else "fp32",
            f"{reason}; {variant.name}: abs rel {100 * int8.get(b, float('nan')):.2f} % vs fp32{tail}",
            auto_b,
            auto_p,
        )
    hint = p if p in ("fp32", "bf16") else "fp32"
    if b == "onnxruntime":
        hint = "fp32"
    return Resolved(b, p, path, hint, reason + tail, auto_b, auto_p)
