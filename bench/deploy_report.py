"""The report of ``bench/deploy.py``: the recommended and the ``auto`` path of each model and
size, the targets and the markdown tables (from the JSON record the bench builds)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from deploy_paths import describe  # noqa: E402
from floors import describe_floors  # noqa: E402

TARGET_SPEEDUP, STRETCH_SPEEDUP, FP32_FLOOR_RATIO, RATE_TARGET, ABS_REL_OK = 8.0, 12.0, 1.3, 0.95, 0.01
INT8_SPEEDUP = 1.5


def recommend(paths: dict[str, dict]) -> dict[tuple, str]:
    """Per (model, size): the fastest path with abs rel <= 1 %; int8 only with trained weights;
    never an experimental variant (the quarter-resolution head: its accuracy is not measured)."""
    best: dict[tuple, str] = {}
    for label, r in paths.items():
        ok = r["abs_rel"] is not None and r["abs_rel"] <= ABS_REL_OK
        if not ok or r.get("experimental") or (r["precision"] == "int8" and r["weights"] != "trained"):
            continue
        key = (r["model"], tuple(r["size"]))
        if key not in best or r["median_ms"] < paths[best[key]]["median_ms"]:
            best[key] = label
    for label in best.values():
        paths[label]["recommended"] = True
    return best


def _fmt(v, spec, scale=1.0, unit=""):
    return "-" if v is None else f"{format(scale * v, spec)}{unit}"


def tables(results: dict, main_key: tuple) -> str:
    paths, ref = results["paths"], results.get("reference")
    ref_ms = paths[ref]["median_ms"] if ref else None
    m = results["machine"]
    load0, load1 = results["load_average"]
    peaks = results["peaks"]
    head = [
        f"Machine: {describe(m)}. Batch 1, median of {results['runs']} round-robin rounds after {results['warmup']} "
        f"warm-up, {results['pause']:g} s idle before each timed call; load average {load0:.1f} at the start, "
        f"{load1:.1f} at the end (shared cores: compare within this table only); run took {results['bench_s'] / 60:.1f} min.",
        "Floors (best of several matmuls): the faster runtime's [each runtime's] (the physical peak of the "
        "CPU's report): "
        + (
            describe_floors(results["floors"])
            if "floors" in results
            else ", ".join(f"{k} {v / 1e9:.0f} G/s" for k, v in peaks.items())
        )
        + ".",
    ]
    cpu = m.get("cpu_features")
    if cpu:
        head.append(
            f"CPU class {cpu['class_label']}: bf16 {cpu['native_bf16'] or 'emulated'}, int8 dot products "
            f"{cpu['int8_dot'] or 'none'}, vector {cpu['vector']}; `auto` marks the path `depthnet.load` runs here."
        )
    main = [(k, r) for k, r in paths.items() if (r["model"], tuple(r["size"])) == main_key or k == ref]
    refs = [k for k, r in paths.items() if r["abs_rel"] is None and k != ref]
    main += [(k, paths[k]) for k in refs if (k, paths[k]) not in main]
    lines = [
        "",
        f"| path | precision | median ms | Hz | vs {ref or 'reference'} | abs rel vs fp32 | within 1.25 | GFLOP | floor ms | latency / floor | recommended | auto |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, r in main:
        lines.append(
            f"| {k} | {r['precision']} | {r['median_ms']:.0f} | {r['hz']:.2f} | "
            f"{_fmt(ref_ms and ref_ms / r['median_ms'], '.2f', unit='x')} | {_fmt(r['abs_rel'], '.3f', 100, ' %')} | "
            f"{_fmt(r.get('delta_1.25'), '.2f', 100, ' %')} | {r['flops'] / 1e9:.1f} | {_fmt(r['floor_ms'], '.0f')} | "
            f"{_fmt(r['floor_ms'] and r['median_ms'] / r['floor_ms'], '.2f', unit='x')} | {'**yes**' if r['recommended'] else ''} | "
            f"{'auto' if r.get('auto') else ''} |"
        )
    lines += [""] + [f"- {t}" for t in results["targets"]] + [f"- {n}" for n in results["notes"]]
    sweep = [(k, r) for k, r in paths.items() if r.get("sweep")]
    if sweep:
        lines += [
            "",
            "Sweep (random weights unless the model is --model with --ckpt; abs rel against the same model's fp32):",
            "",
            "| model | frame | network | backend | precision | median ms | Hz | abs rel vs fp32 | floor ms | head FLOPs | recommended | auto |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        rows = sorted(sweep, key=lambda kr: (kr[1]["model"], -kr[1]["size"][0], kr[1]["median_ms"]))
        for _, r in rows:
            lines.append(
                f"| {r['model']} | {r['size'][0]}x{r['size'][1]} | {r['network_size'][0]}x{r['network_size'][1]} | "
                f"{r['backend']} | {r['precision']} | {r['median_ms']:.1f} | {r['hz']:.1f} | "
                f"{_fmt(r['abs_rel'], '.3f', 100, ' %')} | {_fmt(r['floor_ms'], '.0f')} | "
                f"{_fmt(r.get('head_flops_share'), '.0f', 100, ' %')} | {'**yes**' if r['recommended'] else ''} | "
                f"{'auto' if r.get('auto') else ''} |"
            )
    for label, prof in results.get("profiles", {}).items():
        lines += ["", profile_line(label, prof)]
    return "\n".join(head + lines) + "\n"


def profile_line(label: str, prof: dict) -> str:
    """One OpenVINO per-layer profile (`deploy_paths.ov_profile`) as a sentence: the slowest module
    groups and layer types, in ms."""
    groups = ", ".join(f"{k} {v:.0f}" for k, v in list(prof["by_module"].items())[:8])
    types = ", ".join(f"{k} {v:.0f}" for k, v in list(prof["by_type"].items())[:6])
    return (
        f"Profile of {label} (OpenVINO per-layer, {prof['hint']}; wall {prof['wall_ms']:.0f} ms, "
        f"layers {prof['layers_ms']:.0f} ms): by module (ms) {groups}; by type {types}."
    )


def targets(results: dict, main_key: tuple, gs: dict | None) -> list[str]:
    paths, ref = results["paths"], results.get("reference")
    mine = {
        k: r
        for k, r in paths.items()
        if (r["model"], tuple(r["size"])) == main_key and r["abs_rel"] is not None
    }
    out = []
    best = next((k for k, r in mine.items() if r["recommended"]), None)
    if best and ref:
        sp = paths[ref]["median_ms"] / paths[best]["median_ms"]
        verdict = (
            "met (stretch too)" if sp >= STRETCH_SPEEDUP else "met" if sp >= TARGET_SPEEDUP else "missed"
        )
        out.append(
            f"best path with abs rel <= 1 %: {best}, {sp:.2f}x faster than {ref} (target >= {TARGET_SPEEDUP:g}x, "
            f"stretch {STRETCH_SPEEDUP:g}x), abs rel {100 * paths[best]['abs_rel']:.3f} %: {verdict}"
        )
    elif ref:
        out.append("no path with abs rel <= 1 %: target missed")
    fp32 = [(k, r) for k, r in mine.items() if r["precision"] == "fp32" and r["floor_ms"]]
    if fp32:
        k, r = min(fp32, key=lambda kr: kr[1]["median_ms"])
        ratio = r["median_ms"] / r["floor_ms"]
        phys = results.get("floors", {}).get("physical", {}).get("fp32")
        phys_ms = 1000 * r["flops"] / phys if phys else None
        by = results.get("floors", {}).get("peak_runtime", {}).get("fp32", "matmul")
        out.append(
            f"fastest fp32 path: {k}, {ratio:.2f}x the fp32 floor ({r['floor_ms']:.0f} ms at {by}'s matmul rate; target <= "
            f"{FP32_FLOOR_RATIO:g}x): {'met' if ratio <= FP32_FLOOR_RATIO else 'missed'}"
            + (f"; {r['median_ms'] / phys_ms:.2f}x the physical floor ({phys_ms:.0f} ms)" if phys_ms else "")
        )
    cpu = results["machine"].get("cpu_features") or {}
    out += int8_target(mine, cpu)
    trained = sorted(
        {(r["model"], tuple(r["size"])) for r in paths.values() if r["weights"] == "trained"} - {main_key}
    )
    for key in trained:  # a --ckpt that stands in for a swept model: its int8 error is a trained one
        group = {
            k: r
            for k, r in paths.items()
            if (r["model"], tuple(r["size"])) == key and r["abs_rel"] is not None
        }
        out += int8_target(group, cpu)
    if gs:
        on = gs["pipelined"]
        out.append(
            f"ground station ({gs['path']}, {on['frames']} synthetic frames from memory, {on['boxes']} box read-outs): publication {on['publication_hz']:.2f} Hz = "
            f"{on['rate_vs_inference']:.2f} x 1 / inference time ({on['inference_hz']:.2f} Hz), "
            f"{on['publication_hz'] * paths[gs['path']]['median_ms'] / 1000:.2f} x 1 / the network's median; sequential loop "
            f"{gs['sequential']['rate_vs_inference']:.2f} x (target >= {RATE_TARGET:g} x): "
            f"{'met' if on['rate_vs_inference'] >= RATE_TARGET else 'missed'}"
        )
    return out


def int8_target(mine: dict[str, dict], cpu: dict) -> list[str]:
    """The int8 goal: the fastest int8 path within 1 % >= 1.5x the fastest fp32 path (with native
    bf16 and int8 dot products: the fastest bf16 path)."""
    versus = "bf16" if cpu.get("native_bf16") and cpu.get("int8_dot") else "fp32"
    base = [(k, r) for k, r in mine.items() if r["precision"] == versus and r["abs_rel"] <= ABS_REL_OK]
    int8 = [(k, r) for k, r in mine.items() if r["precision"] == "int8"]
    if not base or not int8:
        return [f"int8 target: no {'int8' if base else versus} path measured"] if base or int8 else []
    kb, rb = min(base, key=lambda kr: kr[1]["median_ms"])
    ok = [(k, r) for k, r in int8 if r["abs_rel"] <= ABS_REL_OK]
    k8, r8 = min(ok or int8, key=lambda kr: kr[1]["median_ms"])
    sp = rb["median_ms"] / r8["median_ms"]
    met = ok and sp >= INT8_SPEEDUP
    weights = "" if r8["weights"] == "trained" else " (random weights: the error says nothing; --ckpt)"
    shown = f"{sp:.3f}" if f"{sp:.2f}" == f"{INT8_SPEEDUP:.2f}" else f"{sp:.2f}"  # no "1.50x: missed"
    return [
        f"int8 target: {k8}, {shown}x faster than the fastest {versus} path {kb} (target >= {INT8_SPEEDUP:g}x), "
        f"abs rel {100 * r8['abs_rel']:.3f} % (<= 1 %){weights}: {'met' if met else 'missed'}"
    ]


def mark_auto(paths: dict[str, dict], features) -> None:
    """Per (model, size), the path `auto` runs (``auto``: true): int8 where an int8 path of that
    model was measured on trained weights within 1 % and at least `INT8_MIN_GAIN` times faster
    than the float path `auto` would run instead (`depthnet.runtime.auto`'s rule, on this run's
    times), else that float path."""
    from depthnet.runtime.auto import INT8_MIN_GAIN, installed_backends
    from depthnet.runtime.cpu import choose

    installed = installed_backends()
    float_choice = choose(features, installed, "onnx", set())
    groups: dict[tuple, list[str]] = {}
    for label, r in paths.items():
        if r["abs_rel"] is not None and not r.get("experimental"):
            groups.setdefault((r["model"], tuple(r["size"])), []).append(label)
    for labels in groups.values():
        float_ms = next(
            (
                paths[k]["median_ms"]
                for k in labels
                if (paths[k]["backend"], paths[k]["precision"])
                == (float_choice.backend, float_choice.precision)
            ),
            None,
        )
        int8 = {
            paths[k]["backend"]
            for k in labels
            if paths[k]["precision"] == "int8"
            and paths[k]["weights"] == "trained"
            and paths[k]["abs_rel"] <= ABS_REL_OK
            and (float_ms is None or paths[k]["median_ms"] * INT8_MIN_GAIN <= float_ms)
        }
        c = choose(features, installed, "onnx", int8)
        backend = {"openvino": "openvino", "onnxruntime": "onnxruntime"}[c.backend]
        match = [k for k in labels if paths[k]["backend"] == backend and paths[k]["precision"] == c.precision]
        if c.precision == "int8" and backend == "onnxruntime":
            match = [k for k in match if paths[k]["kind"].startswith("ORT int8_static")] or match
        for k in match[:1]:
            paths[k]["auto"] = True
