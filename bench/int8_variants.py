"""Which int8 variant of an exported model to deploy on this CPU: speed and error side by side.

    python bench/int8_variants.py model.onnx [--size 480 640] [--runs 5] [--warmup 1]
                                  [--threads N] [--pause 0.3] [--profile] [--json FILE]

Times the network alone on a prepared input, round-robin
(`depthnet.export.variants.time_interleaved`): the fp32 model in OpenVINO with the f32 hint (and the bf16 hint where the
CPU has native bf16) and in ONNX Runtime, and each int8 variant `depthnet.runtime.auto` looks
for next to it that exists (``model.int8_nncf.xml`` and ``model.int8_nncf_acc.xml`` in OpenVINO,
their float layers at the CPU's float precision; ``model.int8_static.onnx`` in ONNX Runtime).
Each int8 variant's error is the one of its record (``<variant>.error.json``, written when it was
quantised and measured: `depthnet quantize`, `depthnet export`); a variant
without a record is timed but has no error, nor has an OpenVINO float path (the error column
is the int8 variants' against the fp32 model in ONNX Runtime, the reference). The table gives
each path's median, its speed-up over the fastest float path of the same run, the error, and
the path `auto` runs. ``--profile`` adds OpenVINO's per-layer profile (PERF_COUNT) of each
OpenVINO int8 variant and of the fastest OpenVINO float path, by module and by layer type: where
int8 gains and where it does not.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count  # noqa: E402
from deploy_paths import OpenVinoPath, cpu_name, load_average, ov_profile  # noqa: E402
from deploy_report import profile_line  # noqa: E402

from depthnet.export.variants import sample_frames, time_interleaved  # noqa: E402
from depthnet.runtime.auto import INT8_VARIANTS, error_record_path, resolve, variant_path  # noqa: E402
from depthnet.runtime.cpu import detect  # noqa: E402
from depthnet.runtime.onnx_runtime import OnnxDepthModel  # noqa: E402
from depthnet.runtime.openvino_runtime import OV_PRECISIONS  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("model", help="the fp32 ONNX model; its int8 variants are looked for beside it")
    p.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument("--runs", type=count(1), default=5, help="timed rounds (median reported)")
    p.add_argument("--warmup", type=count(0), default=1)
    p.add_argument("--pause", type=float, default=0.3, help="idle seconds before each timed call")
    p.add_argument(
        "--threads", type=count(1), default=None, help="inference threads (default: the runtimes')"
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="per-layer profiles of the OpenVINO int8 and fastest float paths",
    )
    p.add_argument("--json", help="write the numbers here")
    return p


def _error(variant: Path) -> float | None:
    try:
        return float(json.loads(error_record_path(variant).read_text())["abs_rel"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def paths_of(model: Path, size, threads, features) -> dict[str, dict]:
    """label -> {backend, precision, file, run, abs_rel}: the float paths and the int8 variants found."""
    from depthnet.runtime.openvino_runtime import OpenVinoDepthModel, openvino_available

    frame = sample_frames(1, *size, seed=123, split="test")[0]
    out = {}

    def add(label, backend, precision, m, file, abs_rel, float_hint=None):
        x, _ = m.prepare(frame)
        out[label] = {
            "backend": backend,
            "precision": precision,
            "float_hint": float_hint,
            "file": str(file),
            "abs_rel": abs_rel,
            "run": lambda m=m, x=x: m.run(x),
        }

    add(
        "ORT fp32", "onnxruntime", "fp32", OnnxDepthModel(model, threads=threads), model, 0.0
    )  # the reference
    static = variant_path(model, "onnxruntime")
    if static.is_file():
        add(
            "ORT int8_static",
            "onnxruntime",
            "int8",
            OnnxDepthModel(static, threads=threads),
            static,
            _error(static),
        )
    if openvino_available():
        float_hints = ["fp32", "bf16"] if features.native_bf16 else ["fp32"]
        for hint in float_hints:
            m = OpenVinoDepthModel(model, hint, size=size, cache=False, threads=threads)
            add(
                f"OpenVINO {hint}", "openvino", hint, m, model, None, hint
            )  # float: its error is not measured here
        for name, _ in INT8_VARIANTS["openvino"]:
            xml = variant_path(model, "openvino", name)
            if xml.is_file():
                m = OpenVinoDepthModel(xml, float_hints[-1], size=size, cache=False, threads=threads)
                add(
                    f"OpenVINO {name} (float layers {float_hints[-1]})",
                    "openvino",
                    "int8",
                    m,
                    xml,
                    _error(xml),
                    float_hints[-1],
                )
    return out


def profiles(model: Path, rows: dict[str, dict], size, threads) -> dict[str, dict]:
    """OpenVINO per-layer profiles (`deploy_paths.ov_profile`) of each OpenVINO int8 path and of
    the fastest OpenVINO float path in ``rows``, on the frame the paths were timed on."""
    import openvino as ov

    from depthnet.runtime.openvino_runtime import shared_core

    ov_rows = {k: r for k, r in rows.items() if r["backend"] == "openvino"}
    floats = [k for k, r in ov_rows.items() if r["precision"] != "int8"]
    chosen = [k for k, r in ov_rows.items() if r["precision"] == "int8"]
    if floats:
        chosen.append(min(floats, key=lambda k: rows[k]["median_ms"]))
    onnx = OnnxDepthModel(model, threads=threads)
    x, _ = onnx.prepare(sample_frames(1, *size, seed=123, split="test")[0])
    out = {}
    for label in chosen:
        r = rows[label]
        m = shared_core().read_model(r["file"])
        m.reshape({m.input(0): ov.PartialShape(list(x.shape))})
        hint = OV_PRECISIONS[r["float_hint"]]  # fp32 -> OpenVINO's f32
        compiled = OpenVinoPath(m, hint, onnx, threads or os.cpu_count() or 1, perf_count=True)
        out[label] = ov_profile(compiled, x)
    return out


def table(rows: dict[str, dict]) -> str:
    fastest_float = min(r["median_ms"] for r in rows.values() if r["precision"] != "int8")
    lines = [
        "| path | file | median ms | Hz | vs fastest float | abs rel vs fp32 | auto |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, r in sorted(rows.items(), key=lambda kv: kv[1]["median_ms"]):
        err = "-" if r["abs_rel"] is None else f"{100 * r['abs_rel']:.3f} %"
        lines.append(
            f"| {label} | {Path(r['file']).name} | {r['median_ms']:.1f} | {1000 / r['median_ms']:.2f} | "
            f"{fastest_float / r['median_ms']:.2f}x | {err} | {'auto' if r['auto'] else ''} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    model = Path(args.model)
    if model.suffix.lower() != ".onnx" or not model.is_file():
        print(
            f"error: {model}: not an ONNX file (the fp32 model its int8 variants sit beside)", file=sys.stderr
        )
        return 2
    features = detect()
    load0 = load_average()
    paths = paths_of(model, tuple(args.size), args.threads, features)
    chosen = resolve(model, features=features)
    print(f"{cpu_name()}: class {features.class_label}; auto: {chosen.line()}", flush=True)
    times = time_interleaved({k: v["run"] for k, v in paths.items()}, args.runs, args.warmup, args.pause)
    rows = {}
    for label, p in paths.items():
        median = float(np.median(times[label]))
        is_auto = p["backend"] == chosen.backend and Path(p["file"]) == Path(chosen.path)
        is_auto = is_auto and (chosen.backend != "openvino" or p["precision"] in ("int8", chosen.hint))
        rows[label] = {k: v for k, v in p.items() if k != "run"} | {
            "median_ms": median,
            "times_ms": times[label],
            "auto": is_auto,
        }
    text = table(rows)
    print(
        f"\n{model.name} at {args.size[0]}x{args.size[1]}, batch 1, median of {args.runs} round-robin rounds "
        f"after {args.warmup} warm-up; load average {load0:.1f} at the start, {load_average():.1f} at the end\n"
    )
    print(text)
    profs = profiles(model, rows, tuple(args.size), args.threads) if args.profile else {}
    for label, prof in profs.items():
        print("\n" + profile_line(label, prof))
    if args.json:
        result = {
            "model": str(model),
            "size": list(args.size),
            "cpu": cpu_name(),
            "cpu_features": features.to_dict(),
            "auto": chosen.to_dict(),
            "paths": rows,
            "profiles": profs,
        }
        Path(args.json).write_text(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
