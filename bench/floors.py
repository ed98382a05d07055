"""The FLOP floors of ``bench/deploy.py``: matmuls sized by time, in PyTorch and in OpenVINO, and
the physical peak of the CPU's report (`depthnet.runtime.cpu.CpuFeatures.peak_flops`).

Each matmul floor grows n (256, 512, ...) until one n x n matmul takes about ``max_s / 8`` (the
next size would take 8x longer than ``max_s``), then keeps the best of the repetitions that fit
``budget_s``: the best, because background load only ever slows a run down. A precision the
CPU only emulates (bf16 without AMX-BF16 / AVX512-BF16) is skipped with a note: its "floor"
would be the emulation's speed (100 s for one 4096^3 bf16 matmul on an AVX2-only EPYC). The
floor of a precision is the faster runtime's (a floor that some path beats is no floor).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

PRECISIONS = ("fp32", "bf16", "int8")


def _sized(
    make: Callable[[int], Callable[[], object]], max_s: float, budget_s: float, max_n: int, max_reps: int = 20
) -> dict:
    """Grow n until one call takes >= max_s / 8 (or n reaches max_n), then the best OP/s of
    calls within budget_s. ``make(n)`` returns the call (it has run once: the warm-up)."""
    n, call = 256, None
    while True:
        call = make(n)
        t0 = time.perf_counter()
        call()
        dt = time.perf_counter() - t0
        if dt * 8 > max_s or n * 2 > max_n:
            break
        n *= 2
    best, spent, reps = dt, dt, 1
    while spent < budget_s and reps < max_reps:
        t0 = time.perf_counter()
        call()
        d = time.perf_counter() - t0
        best, spent, reps = min(best, d), spent + d, reps + 1
    return {"n": n, "ops_per_s": 2 * n**3 / best, "best_s": best, "reps": reps}


def _torch(precision: str):
    import torch

    def make(n):
        if precision == "int8":
            a = torch.randint(-64, 64, (n, n), dtype=torch.int8)
            b = torch.randint(-64, 64, (n, n), dtype=torch.int8)

            def call():
                return torch._int_mm(a, b)
        else:
            dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}[precision]
            a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)

            def call():
                return torch.mm(a, b)

        call()
        return call

    return make


def _openvino(precision: str, threads: int):
    import openvino as ov
    import openvino.opset13 as ops

    def fq(x, lo, hi):
        c = [ops.constant(np.float32(v)) for v in (lo, hi, lo, hi)]
        return ops.fake_quantize(x, *c, 256)

    def make(n):
        rng = np.random.default_rng(0)
        a = ops.parameter([n, n], ov.Type.f32)
        b = ops.constant(rng.standard_normal((n, n), dtype=np.float32))
        out = (
            ops.matmul(fq(a, 0, 1), fq(b, -1, 1), False, False)
            if precision == "int8"
            else ops.matmul(a, b, False, False)
        )
        config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": int(threads)}
        config["INFERENCE_PRECISION_HINT"] = "bf16" if precision == "bf16" else "f32"
        if precision == "int8":  # the layers around the int8 matmul
            config.pop("INFERENCE_PRECISION_HINT")
        compiled = ov.Core().compile_model(ov.Model([out], [a]), "CPU", config)
        request, x = compiled.create_infer_request(), rng.random((n, n), dtype=np.float32)

        def call():
            return request.infer({0: x})

        call()
        return call

    return make


def measure_floors(
    features,
    threads: int,
    *,
    max_s: float = 0.5,
    budget_s: float = 1.5,
    max_n: int = 4096,
    max_reps: int = 20,
    include_emulated: bool = False,
    log=print,
) -> dict:
    """Per precision and runtime the matmul rate, the best of the runtimes (``peaks``), the
    physical peak, and notes on what was skipped. A runtime that fails is noted, not fatal."""
    runtimes = {"pytorch": _torch}
    try:
        import openvino  # noqa: F401

        runtimes["openvino"] = lambda p: _openvino(p, threads)
    except ImportError:
        pass
    by_runtime: dict[str, dict[str, dict]] = {p: {} for p in PRECISIONS}
    notes: list[str] = []
    for precision in PRECISIONS:
        lacking = features.lacks(precision)
        if lacking and not include_emulated:
            notes.append(
                f"{precision} floor skipped: this CPU has no {lacking} (emulated; --all measures it)"
            )
            continue
        for name, maker in runtimes.items():
            t0 = time.perf_counter()
            try:
                by_runtime[precision][name] = r = _sized(maker(precision), max_s, budget_s, max_n, max_reps)
            except Exception as e:  # e.g. torch._int_mm missing on this build
                notes.append(f"{precision} floor on {name} failed: {type(e).__name__}: {e}")
                continue
            log(
                f"  floor {precision} {name}: n={r['n']}, {r['ops_per_s'] / 1e9:.0f} G/s ({time.perf_counter() - t0:.1f} s)"
            )
    peaks = {p: max(v["ops_per_s"] for v in rs.values()) for p, rs in by_runtime.items() if rs}
    physical = {p: features.peak_flops(p) for p in PRECISIONS}
    return {
        "peaks": peaks,
        "peak_runtime": {p: max(rs, key=lambda k: rs[k]["ops_per_s"]) for p, rs in by_runtime.items() if rs},
        "by_runtime": by_runtime,
        "physical": {p: v for p, v in physical.items() if v},
        "notes": notes,
    }


def describe_floors(f: dict) -> str:
    parts = []
    for p in PRECISIONS:
        unit = "GOP/s" if p == "int8" else "GFLOP/s"
        phys = f["physical"].get(p)
        phys_s = f" (physical {phys / 1e9:.0f})" if phys else ""
        if p in f["peaks"]:
            rs = ", ".join(f"{k} {v['ops_per_s'] / 1e9:.0f}" for k, v in f["by_runtime"][p].items())
            parts.append(f"{p} {f['peaks'][p] / 1e9:.0f} {unit} [{rs}]{phys_s}")
        elif phys:
            parts.append(f"{p} not measured{phys_s}")
    return "; ".join(parts)
