"""What this CPU has for each precision, in one place, and the ``auto`` choice of runtime and
precision that follows from it (torch-free).

`detect` merges three reports into a `CpuFeatures`: the instruction-set flags of py-cpuinfo (a
base dependency; on Linux it reads /proc/cpuinfo and CPUID), OpenVINO's own
``OPTIMIZATION_CAPABILITIES`` of its CPU plugin (where openvino is installed: ``BF16`` there
means the plugin runs bf16 natively) and PyTorch's ``torch.backends.cpu.get_cpu_capability()``
(the kernel set ATen dispatches to; only when torch is already imported, or when asked). No
flag is parsed by hand.

What decides the speed of a precision on a CPU:

* native bf16: AMX-BF16 (Intel Sapphire Rapids and later) or AVX512-BF16 (Cooper Lake, AMD
  Zen 4 / Zen 5), or the Armv8.6 BF16 extension; elsewhere PyTorch emulates bf16 (converting
  every element: 9x slower than fp32 on an AVX2-only EPYC, docs/benchmarks.md) and OpenVINO
  refuses the hint;
* int8 dot products: AMX-INT8, AVX512-VNNI, AVX-VNNI, Arm I8MM / dot product; without them int8
  still runs (AVX2's 16-bit multiply-adds) at about twice the fp32 rate at most;
* the fp32 peak: vector width x FMA units x cores x clock (`CpuFeatures.peak_flops`).

`choose` is a pure function of such a report, the installed runtimes and the model's kind:
tests fake the report. The order it follows is the measured one of docs/benchmarks.md (one
table per CPU class): OpenVINO is the fastest runtime of an exported model on all three
classes measured (AMX Xeon, AVX-512 with BF16, AVX2 only), then ONNX Runtime; a checkpoint
runs on PyTorch. bf16 only where it is native; int8 only where a variant whose error was
measured exists, and not on AMX, where bf16 runs at the int8 rate.
"""

from __future__ import annotations

import functools
import os
import platform
import sys
import warnings
from collections.abc import Collection, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

#: the flags that decide a precision's speed, in py-cpuinfo's spelling without underscores
#: (py-cpuinfo lists some both ways: avx512_vnni and avx512vnni)
RELEVANT_FLAGS = (
    "fma",
    "avx2",
    "avx512f",
    "avx512bw",
    "avx512vnni",
    "avxvnni",
    "avx512bf16",
    "avx512fp16",
    "amxbf16",
    "amxint8",
    "amxfp16",
    # aarch64
    "asimd",
    "asimddp",
    "sve",
    "sve2",
    "bf16",
    "i8mm",
)

#: cpu class -> its label in the docs' tables
CPU_CLASSES = {
    "amx": "AMX Xeon",
    "avx512_bf16": "AVX-512 with BF16",
    "avx512": "AVX-512 without BF16",
    "avx2": "AVX2 only",
    "arm": "aarch64",
    "other": "other",
}

#: what `choose` falls back to when nothing better is measured
BACKEND_ORDER = ("openvino", "onnxruntime")
MODEL_KINDS = ("checkpoint", "onnx", "openvino_ir")
AUTO = "auto"


def _canon(flag: str) -> str:
    return flag.lower().replace("_", "")


@dataclass(frozen=True)
class CpuFeatures:
    """One CPU's report: where each field came from is in ``sources``.

    ``flags``: the `RELEVANT_FLAGS` it has (underscores dropped). ``openvino_caps``: OpenVINO's
    ``OPTIMIZATION_CAPABILITIES`` (None: openvino not installed). ``torch_capability``: PyTorch's
    dispatch level (None: torch not consulted). ``hz``: the advertised clock (Hz, None unknown).
    """

    name: str = "unknown CPU"
    arch: str = "x86_64"
    vendor: str = ""
    flags: frozenset[str] = frozenset()
    physical_cores: int = 1
    logical_cpus: int = 1
    hz: float | None = None
    openvino_caps: tuple[str, ...] | None = None
    torch_capability: str | None = None
    sources: tuple[str, ...] = ()
    fma_units: int = field(default=2)  # per core; two FMA pipes on the x86 cores since Haswell / Zen

    def has(self, *names: str) -> bool:
        """Whether any of the flags `names` (any spelling) is present."""
        return any(_canon(n) in self.flags for n in names)

    @property
    def is_arm(self) -> bool:
        return self.arch.lower() in ("aarch64", "arm64")

    @property
    def native_bf16(self) -> str | None:
        """The feature that runs bf16 natively (AMX-BF16, AVX512-BF16, ARM BF16), None: emulated.

        The flags decide where py-cpuinfo gave them; OpenVINO's BF16 capability otherwise."""
        if self.has("amx_bf16"):
            return "AMX-BF16"
        if self.has("avx512_bf16"):
            return "AVX512-BF16"
        if self.is_arm and self.has("bf16"):
            return "ARM BF16"
        if not self.flags and self.openvino_caps and "BF16" in self.openvino_caps:
            return "BF16 (OpenVINO's report)"
        return None

    @property
    def int8_dot(self) -> str | None:
        """The int8 dot-product feature (AMX-INT8, AVX512-VNNI, AVX-VNNI, ARM I8MM / DOTPROD), or None."""
        for flag, label in (
            ("amx_int8", "AMX-INT8"),
            ("avx512_vnni", "AVX512-VNNI"),
            ("avx_vnni", "AVX-VNNI"),
            ("i8mm", "ARM I8MM"),
            ("asimddp", "ARM DOTPROD"),
        ):
            if self.has(flag):
                return label
        return None

    @property
    def vector(self) -> str:
        """The widest vector unit: AVX-512, AVX2, SVE, NEON or scalar."""
        if self.has("avx512f"):
            return "AVX-512"
        if self.has("avx2"):
            return "AVX2"
        if self.is_arm:
            return "SVE" if self.has("sve") else "NEON"
        return "scalar"

    @property
    def vector_bits(self) -> int:
        """The vector width counted by the peak (SVE: 128, the common implementation width)."""
        return {"AVX-512": 512, "AVX2": 256, "SVE": 128, "NEON": 128}.get(self.vector, 64)

    @property
    def cpu_class(self) -> str:
        """amx | avx512_bf16 | avx512 | avx2 | arm | other (the keys of `CPU_CLASSES`)."""
        if self.has("amx_bf16"):
            return "amx"
        if self.is_arm:
            return "arm"
        if self.vector == "AVX-512":
            return "avx512_bf16" if self.native_bf16 else "avx512"
        return "avx2" if self.vector == "AVX2" else "other"

    @property
    def float_precision(self) -> str:
        """The fastest float precision this CPU runs natively: bf16 where it has AMX-BF16 or
        AVX512-BF16 (or Armv8.6 BF16), else fp32 (the float half of what ``auto`` picks)."""
        return "bf16" if self.native_bf16 else "fp32"

    @property
    def class_label(self) -> str:
        return CPU_CLASSES[self.cpu_class]

    def lacks(self, precision: str) -> str | None:
        """The feature this CPU lacks for `precision` to run natively (None: native or not a
        question of the CPU). bf16 without AMX-BF16 / AVX512-BF16 is emulated; fp16 without
        AVX512-FP16 / AMX-FP16 is converted to fp32 element by element."""
        if precision == "bf16" and not self.native_bf16:
            return "ARM BF16 (Armv8.6)" if self.is_arm else "AMX-BF16 or AVX512-BF16"
        if precision == "fp16" and not self.has("avx512_fp16", "amx_fp16") and not self.is_arm:
            return "AVX512-FP16 or AMX-FP16"
        return None

    def emulated(self, precision: str) -> bool:
        return self.lacks(precision) is not None

    def peak_flops(self, precision: str = "fp32") -> float | None:
        """The physical peak (FLOP/s; int8 OP/s) of all physical cores: lanes x 2 (an FMA is two
        operations) x FMA units x cores x clock. bf16 with AVX512-BF16 counts 2x the fp32 lanes
        (a bf16 pair per lane), AMX 16x the AVX-512 fp32 rate (a tile multiply of 16x32 x 32x16
        every 16 cycles: 1024 multiply-adds per cycle); int8: 4x the fp32 lanes with VNNI or dot
        products, 2x without, AMX-INT8 twice AMX-BF16. None without a clock or for an emulated
        precision."""
        if not self.hz:
            return None
        fp32 = (self.vector_bits // 32) * 2 * self.fma_units * self.physical_cores * self.hz
        if precision == "fp32":
            return fp32
        if precision in ("bf16", "fp16"):
            if self.emulated(precision):
                return None
            return fp32 * (16 if self.has("amx_bf16") else 2)
        if precision == "int8":
            if self.has("amx_int8"):
                return fp32 * 32
            return fp32 * (4 if self.int8_dot else 2)
        raise ValueError(f"unknown precision {precision!r}")

    def to_dict(self) -> dict[str, Any]:
        """The JSON record of a benchmark (sorted flags, derived features included)."""
        d = asdict(self)
        d["flags"] = sorted(self.flags)
        d.update(
            cpu_class=self.cpu_class,
            class_label=self.class_label,
            native_bf16=self.native_bf16,
            int8_dot=self.int8_dot,
            vector=self.vector,
            peak_gflops={
                p: (v / 1e9 if v else None) for p in ("fp32", "bf16", "int8") for v in [self.peak_flops(p)]
            },
        )
        return d

    def describe(self) -> str:
        """One line: name, class, what each precision has."""
        clock = f"{self.hz / 1e9:.2f} GHz" if self.hz else "clock unknown"
        return (
            f"{self.name} ({self.arch}, {self.physical_cores} physical cores / {self.logical_cpus} logical, {clock}): "
            f"class {self.class_label}; vector {self.vector}{' + FMA' if self.has('fma') else ''}; "
            f"bf16 {self.native_bf16 or 'emulated'}; int8 dot products {self.int8_dot or 'none'}"
        )


# ----------------------------------------------------------------------------- detection
def physical_cores() -> int:
    """Distinct (package, core) pairs of sysfs; os.cpu_count() where that is not readable."""
    seen = set()
    for cpu in Path("/sys/devices/system/cpu").glob("cpu[0-9]*"):
        try:
            pkg = (cpu / "topology" / "physical_package_id").read_text().strip()
            core = (cpu / "topology" / "core_id").read_text().strip()
        except OSError:
            continue
        seen.add((pkg, core))
    return len(seen) or os.cpu_count() or 1


def from_reports(
    cpuinfo: dict[str, Any] | None,
    openvino_caps: Iterable[str] | None = None,
    torch_capability: str | None = None,
    *,
    cores: int | None = None,
    logical: int | None = None,
) -> CpuFeatures:
    """A `CpuFeatures` from the raw reports (py-cpuinfo's ``get_cpu_info()`` dict, OpenVINO's
    capability list, torch's capability string): what `detect` does after asking, and what
    tests call with reports of CPUs they do not run on."""
    info = cpuinfo or {}
    raw = {_canon(f) for f in info.get("flags", [])}
    flags = frozenset(f for f in raw if f in RELEVANT_FLAGS)
    hz = info.get("hz_advertised") or info.get("hz_actual")
    hz = float(hz[0]) if isinstance(hz, (list, tuple)) and hz and hz[0] else None
    arch = str(info.get("arch_string_raw") or platform.machine() or "unknown")
    sources = tuple(
        s
        for s, present in (
            ("py-cpuinfo", cpuinfo is not None),
            ("openvino", openvino_caps is not None),
            ("torch", torch_capability is not None),
        )
        if present
    )
    return CpuFeatures(
        name=str(info.get("brand_raw") or platform.processor() or "unknown CPU"),
        arch=arch,
        vendor=str(info.get("vendor_id_raw") or ""),
        flags=flags,
        physical_cores=int(cores or physical_cores()),
        logical_cpus=int(logical or info.get("count") or os.cpu_count() or 1),
        hz=hz,
        openvino_caps=None if openvino_caps is None else tuple(openvino_caps),
        torch_capability=torch_capability,
        sources=sources,
    )


def _cpuinfo_report() -> dict[str, Any] | None:
    try:
        import cpuinfo
    except ImportError:
        return None
    try:
        return cpuinfo.get_cpu_info()
    except Exception:  # py-cpuinfo probes in a child process; a sandbox may refuse it
        return None


def _openvino_caps() -> tuple[str, ...] | None:
    try:
        from depthnet.runtime.openvino_runtime import shared_core

        return tuple(shared_core().get_property("CPU", "OPTIMIZATION_CAPABILITIES"))
    except Exception:  # openvino missing or without a CPU plugin
        return None


def _torch_capability(import_torch: bool) -> str | None:
    torch = sys.modules.get("torch")
    if torch is None and import_torch:
        try:
            import torch
        except ImportError:
            return None
    if torch is None:
        return None
    try:
        return str(torch.backends.cpu.get_cpu_capability())
    except Exception:
        return None


@functools.cache
def detect(import_torch: bool = False) -> CpuFeatures:
    """This machine's `CpuFeatures` (cached: about a second the first time, py-cpuinfo's probe).

    torch is consulted when it is already imported, or with ``import_torch=True``."""
    return from_reports(_cpuinfo_report(), _openvino_caps(), _torch_capability(import_torch))


# ----------------------------------------------------------------------------- the auto choice
class Choice(NamedTuple):
    backend: str
    precision: str
    reason: str


def choose(
    features: CpuFeatures,
    installed_backends: Collection[str],
    model_kind: str,
    int8_available: Collection[str] | bool = (),
) -> Choice:
    """The runtime and precision ``auto`` means for a model of `model_kind` on `features`.

    ``installed_backends``: runtime names importable here (onnxruntime, openvino, torch).
    ``model_kind``: checkpoint (runs on PyTorch), onnx (an exported file: OpenVINO or ONNX
    Runtime) or openvino_ir (an ``.xml``: OpenVINO). ``int8_available``: the backends that have
    an int8 variant of this model with a measured error within the bound (`depthnet.runtime.auto`
    finds them); True for any. Returns (backend, precision, reason in words)."""
    if model_kind not in MODEL_KINDS:
        raise ValueError(f"model kind must be one of {MODEL_KINDS}, got {model_kind!r}")
    installed = set(installed_backends)
    int8 = set(BACKEND_ORDER) if int8_available is True else set(int8_available or ())
    bf16 = features.native_bf16
    cls = features.class_label
    float_precision = "bf16" if bf16 else "fp32"
    why_float = (
        f"bf16 native ({bf16})" if bf16 else f"fp32 (bf16 would be emulated: no {features.lacks('bf16')})"
    )
    if model_kind == "checkpoint":
        return Choice("torch", float_precision, f"{cls}: a checkpoint runs on PyTorch; {why_float}")
    if model_kind == "openvino_ir":
        return Choice("openvino", float_precision, f"{cls}: an OpenVINO IR; float layers {why_float}")
    runtimes = [b for b in BACKEND_ORDER if b in installed] or ["onnxruntime"]
    if features.cpu_class != "amx":
        for backend in runtimes:
            if backend in int8:
                dot = features.int8_dot or "no int8 dot products, AVX2 multiply-adds"
                return Choice(
                    backend,
                    "int8",
                    f"{cls}: the measured int8 variant on {backend} ({dot}), faster than {why_float}",
                )
    backend = runtimes[0]
    if backend == "onnxruntime":
        return Choice(
            "onnxruntime",
            "fp32",
            f"{cls}: ONNX Runtime (OpenVINO, faster on every CPU class measured, is not installed); fp32 "
            "(an ONNX Runtime model's precision is its file's)",
        )
    note = "; bf16 as fast as int8 on AMX" if features.cpu_class == "amx" and int8 else ""
    return Choice(
        "openvino", float_precision, f"{cls}: OpenVINO, the fastest runtime measured; {why_float}{note}"
    )


_WARNED: set[tuple[str, str]] = set()


def warn_emulated(features: CpuFeatures, precision: str, where: str = "") -> bool:
    """Warn once per process and precision when `precision` was asked for explicitly and this
    CPU only emulates it (RuntimeWarning naming the missing feature); True if it warned."""
    lacking = features.lacks(precision)
    if lacking is None or (precision, where) in _WARNED:
        return False
    _WARNED.add((precision, where))
    warnings.warn(
        f"precision {precision!r}{' on ' + where if where else ''}: this CPU ({features.name}) has no "
        f"{lacking}, so {precision} is emulated and slower than fp32; precision='auto' picks "
        f"{features.float_precision} here",
        RuntimeWarning,
        stacklevel=3,
    )
    return True
