"""Deployment latency of depthnet on this CPU, every path side by side in one run, against
transformers' GLPN-B4 in eager PyTorch and the machine's FLOP floors.

    python bench/deploy.py [--ckpt CKPT] [--runs 3] [--json FILE] [--out-md FILE]
    python bench/deploy.py --sweep [--sweep-models depthnet_b0,depthnet_b2,depthnet_b4]
        [--sweep-sizes 480x640,240x320] [--sweep-decoder-widths 64]

Default run (depthnet_b4, 480x640 frames, batch 1): PyTorch eager fp32 and bf16 channels_last
(`TorchDepthModel`), ONNX Runtime fp32 / fp16 / int8 (MatMul-only dynamic, static QDQ),
OpenVINO fp32 / bf16 / NNCF int8 on the same ONNX file, beside GLPN-B4 and glpdepth_b4 in eager
PyTorch. ``--sweep`` adds the speed / accuracy table of the smaller variants at each size (the
same backends and precisions), so a user can pick the model that reaches their frame rate.

What each path reports (``paths`` of the JSON; bench/deploy_paths.py builds them): ``model``,
``size`` (the frame's [h, w]; ``network_size`` is what the network is fed), ``backend``,
``precision`` (fp32 / bf16 / fp16 / int8), ``median_ms`` (the network alone on a prepared
input, median of ``--runs``), ``hz``, ``floor_ms`` (its FLOPs at the matmul peak of its
precision), ``abs_rel`` (a fraction: the depth on synthetic frames against the same model's
fp32 depth in ONNX Runtime; None for the references of another architecture), ``weights``
(``trained`` with --ckpt, else ``random``) and ``recommended`` (per model and size: the
fastest path with abs rel <= 1 %, an int8 path only when its error was measured on trained
weights).

The floors are measured each run: the best of ``--floor-reps`` n x n matmuls in fp32, bf16 and
int8 (`torch._int_mm`), the best because background load only ever slows a run down. fp16
paths are held to the bf16 peak. Targets (reported, not asserted; depthnet_b4 at 480x640):

* the best path with abs rel vs fp32 <= 1 % is >= 8x faster than GLPN-B4 eager (stretch 12x);
* the fastest fp32 path is within 1.3x of the fp32 floor;
* the ground station, pipelined, publishes at >= 0.95 x 1 / inference time of that best path
  (``--gs-frames`` frames from memory: a stream faster than the model).

Where a target is missed, the OpenVINO per-layer profile (``--profile``, on by default) of the
best OpenVINO path and of OpenVINO fp32 says where the time goes. Every path is built first,
then timed round-robin (one call of each path per round, ``--pause`` s idle before each call so
no thread pool still spins from the path before), so all paths share the background load of
these shared machines: compare timings only within one run. The load average at the start and
the end is recorded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from depthnet.export.exporter import export_onnx
from depthnet.export.variants import sample_frames
from depthnet.models import build_model
from depthnet.station.sources import SyntheticSource

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count, seconds, side  # noqa: E402
from deploy_paths import (  # noqa: E402
    ComboSpec,
    build_paths,
    describe,
    floor_ms,
    floors,
    ground_station_rate,
    load_average,
    machine,
    ov_profile,
    quarter_head,
    reference_path,
    sizes_of,
)

BASELINE_PATH = "transformers GLPN-B4 eager"
TARGET_SPEEDUP, STRETCH_SPEEDUP, FP32_FLOOR_RATIO, RATE_TARGET, ABS_REL_OK = 8.0, 12.0, 1.3, 0.95, 0.01


def time_interleaved(paths: dict, runs: int, warmup: int, pause: float = 0.0) -> dict[str, list[float]]:
    """Latency (ms) of every path, timed round-robin: each round runs every path once, the
    starting path rotating, so all paths see the same background load over time (these
    machines are shared; timing the paths one after the other would compare load, not code).

    ``pause`` seconds of sleep before each timed call let the previous path's thread pool go
    idle: ONNX Runtime's intra-op threads and PyTorch's OpenMP threads spin-wait for a while
    after a run, and without a pause they take cores from whichever path runs next."""
    names = list(paths)
    for _ in range(warmup):
        for name in names:
            paths[name]()
    times: dict[str, list[float]] = {name: [] for name in names}
    for r in range(runs):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            if pause:
                time.sleep(pause)
            t0 = time.perf_counter()
            paths[name]()
            times[name].append(1000.0 * (time.perf_counter() - t0))
    return times


def glpn_reference():
    """transformers' GLPN-B4 (`depthnet.models.reference`), or (None, None) without transformers."""
    from depthnet.models.reference import GLPN_B4_SIZES, glpn_b4

    net = glpn_b4()
    if net is None:
        return None, None
    from transformers import GLPNConfig

    defaults, used = GLPNConfig(), net.net.config
    note = (
        f"GLPNConfig() defaults: hidden_sizes {list(defaults.hidden_sizes)}, depths {list(defaults.depths)} (MiT-B0); "
        f"used: hidden_sizes {list(used.hidden_sizes)}, depths {list(used.depths)} (MiT-B4)"
    )
    assert list(used.hidden_sizes) == GLPN_B4_SIZES["hidden_sizes"]
    assert list(used.depths) == GLPN_B4_SIZES["depths"]
    return net.eval(), note


def csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python bench/deploy.py", description=__doc__.split("\n")[0])
    p.add_argument("--height", type=side(32), default=480)
    p.add_argument("--width", type=side(32), default=640)
    p.add_argument("--runs", type=count(1), default=3, help="timed runs per path (median reported)")
    p.add_argument("--warmup", type=count(0), default=1)
    p.add_argument(
        "--pause",
        type=seconds,
        default=1.0,
        help="seconds of idle before each timed call, so no thread pool still spins from the previous path",
    )
    p.add_argument(
        "--threads", type=count(1), default=None, help="intra-op threads (default: physical cores)"
    )
    p.add_argument("--model", default="depthnet_b4")
    p.add_argument("--reference-model", default="glpdepth_b4", help="our eager GLPDepth ('' for none)")
    p.add_argument("--ckpt", help="trained depthnet checkpoint of --model (else random init)")
    p.add_argument(
        "--precisions",
        default="fp16,int8_dynamic_matmul,int8_static",
        help="reduced-precision ONNX Runtime paths: fp16, fp16_head32, int8_dynamic, int8_dynamic_matmul, "
        "int8_static (int8_dynamic: ~5x slower than fp32 on CPU, ConvInteger)",
    )
    p.add_argument("--int8-ops", default="MatMul,Conv", help="ops quantised by int8_dynamic / int8_static")
    p.add_argument(
        "--torch-precisions", default="bf16", help="PyTorch reduced precisions besides fp32 ('' none)"
    )
    p.add_argument("--ov-precisions", default="fp32,bf16,int8", help="OpenVINO paths ('' none)")
    p.add_argument(
        "--calibration-frames", type=count(1), default=4, help="synthetic frames for the int8 ranges"
    )
    p.add_argument("--eval-frames", type=count(1), default=2, help="synthetic frames for the error vs fp32")
    p.add_argument("--floor-size", type=count(256), default=4096, help="n of the n x n floor matmuls")
    p.add_argument("--floor-reps", type=count(1), default=5, help="matmuls per precision (the best counts)")
    p.add_argument(
        "--gs-frames", type=count(0), default=8, help="frames of the ground-station rate check (0: skip)"
    )
    p.add_argument(
        "--profile", action=argparse.BooleanOptionalAction, default=True, help="OpenVINO per-layer profile"
    )
    p.add_argument("--sweep", action="store_true", help="also the smaller variants at each --sweep-sizes")
    p.add_argument("--sweep-models", default="depthnet_b0,depthnet_b2,depthnet_b4")
    p.add_argument(
        "--sweep-sizes", type=sizes_of, default=sizes_of("480x640,240x320"), help="frame sizes HxW,..."
    )
    p.add_argument(
        "--sweep-decoder-widths",
        default="64",
        help="decoder widths of the swept models (64: the paper's), e.g. 32,64",
    )
    p.add_argument(
        "--sweep-heads",
        default="full",
        help="head variants of the swept depthnet models: full (the paper's), quarter (the head at 1/4 "
        "resolution, logits upsampled x4: timing only, untrained)",
    )
    p.add_argument("--no-glpn", action="store_true", help="skip transformers' GLPN-B4")
    p.add_argument("--workdir", help="keep the ONNX files here (default: a temporary folder)")
    p.add_argument("--json", help="write all numbers here")
    p.add_argument("--out-md", help="write the markdown tables here")
    return p


def _combos(args, main_net, weights, workdir, log):
    """(spec, is the main combo) for the main model at the main size, then the sweep's."""
    exported: dict[tuple[str, int], Path] = {}

    def onnx_for(name, width, net):
        key = (name, width)
        if key not in exported:
            path = workdir / f"{name}_d{width}.onnx"
            t0 = time.perf_counter()
            export_onnx(net, path)
            log(f"exported {path.name} in {time.perf_counter() - t0:.1f} s")
            exported[key] = path
        return exported[key]

    common = dict(
        torch_precisions=["fp32", *csv(args.torch_precisions)],
        ort_precisions=["fp32", *csv(args.precisions)],
        ov_precisions=csv(args.ov_precisions),
        int8_ops=csv(args.int8_ops) or None,
        calibration_frames=args.calibration_frames,
        eval_frames=args.eval_frames,
    )
    main_width = main_net.config.decoder_channels
    main_size = (args.height, args.width)
    yield (
        ComboSpec(
            args.model,
            main_net,
            main_size,
            weights,
            onnx_for(f"{args.model}_full", main_width, main_net),
            **common,
        ),
        True,
    )
    if not args.sweep:
        return
    for name in csv(args.sweep_models):
        for width in (int(v) for v in csv(args.sweep_decoder_widths)):
            if name == args.model and width == main_width:
                net, w = main_net, weights
            else:
                torch.manual_seed(0)
                net, w = build_model(name, decoder_channels=width).eval(), "random"
            for head in csv(args.sweep_heads):
                variant = net if head == "full" else quarter_head(net)
                label = name + (f" (decoder {width})" if width != 64 else "")
                label += " (head at 1/4)" if head == "quarter" else ""
                for size in args.sweep_sizes:
                    if (name, width, head, size) == (args.model, main_width, "full", main_size):
                        continue
                    onnx = onnx_for(f"{name}_{head}", width, variant)
                    spec = ComboSpec(label, variant, size, w, onnx, **common)
                    spec.suffix = f" @{size[0]}x{size[1]}"
                    spec.experimental = head != "full"
                    yield spec, False


def _record(path, times, peaks) -> dict:
    rec = {
        "model": path.model,
        "size": list(path.size),
        "network_size": list(path.network_size),
        "backend": path.backend,
        "precision": path.precision,
        "kind": path.kind,
        "weights": path.weights,
        "flops": path.flops,
        "median_ms": statistics.median(times),
        "min_ms": min(times),
        "max_ms": max(times),
        "times_ms": times,
        "floor_ms": floor_ms(path.flops, path.precision, peaks),
        "abs_rel": None,
        "recommended": False,
        **path.info,
    }
    rec["hz"] = 1000.0 / rec["median_ms"]
    return rec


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
        "Floors (best of several matmuls): "
        + ", ".join(f"{k} {v / 1e9:.0f} G{'OP' if k == 'int8' else 'FLOP'}/s" for k, v in peaks.items())
        + ".",
    ]
    main = [(k, r) for k, r in paths.items() if (r["model"], tuple(r["size"])) == main_key or k == ref]
    refs = [k for k, r in paths.items() if r["abs_rel"] is None and k != ref]
    main += [(k, paths[k]) for k in refs if (k, paths[k]) not in main]
    lines = [
        "",
        f"| path | precision | median ms | Hz | vs {ref or 'reference'} | abs rel vs fp32 | within 1.25 | GFLOP | floor ms | latency / floor | recommended |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, r in main:
        lines.append(
            f"| {k} | {r['precision']} | {r['median_ms']:.0f} | {r['hz']:.2f} | "
            f"{_fmt(ref_ms and ref_ms / r['median_ms'], '.2f', unit='x')} | {_fmt(r['abs_rel'], '.3f', 100, ' %')} | "
            f"{_fmt(r.get('delta_1.25'), '.2f', 100, ' %')} | {r['flops'] / 1e9:.1f} | {_fmt(r['floor_ms'], '.0f')} | "
            f"{_fmt(r['floor_ms'] and r['median_ms'] / r['floor_ms'], '.2f', unit='x')} | {'**yes**' if r['recommended'] else ''} |"
        )
    lines += [""] + [f"- {t}" for t in results["targets"]] + [f"- {n}" for n in results["notes"]]
    sweep = [(k, r) for k, r in paths.items() if r.get("sweep")]
    if sweep:
        lines += [
            "",
            "Sweep (random weights unless the model is --model with --ckpt; abs rel against the same model's fp32):",
            "",
            "| model | frame | network | backend | precision | median ms | Hz | abs rel vs fp32 | floor ms | head FLOPs | recommended |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        rows = sorted(sweep, key=lambda kr: (kr[1]["model"], -kr[1]["size"][0], kr[1]["median_ms"]))
        for _, r in rows:
            lines.append(
                f"| {r['model']} | {r['size'][0]}x{r['size'][1]} | {r['network_size'][0]}x{r['network_size'][1]} | "
                f"{r['backend']} | {r['precision']} | {r['median_ms']:.1f} | {r['hz']:.1f} | "
                f"{_fmt(r['abs_rel'], '.3f', 100, ' %')} | {_fmt(r['floor_ms'], '.0f')} | "
                f"{_fmt(r.get('head_flops_share'), '.0f', 100, ' %')} | {'**yes**' if r['recommended'] else ''} |"
            )
    for label, prof in results.get("profiles", {}).items():
        groups = ", ".join(f"{k} {v:.0f}" for k, v in list(prof["by_module"].items())[:8])
        types = ", ".join(f"{k} {v:.0f}" for k, v in list(prof["by_type"].items())[:6])
        lines += [
            "",
            f"Profile of {label} (OpenVINO per-layer, {prof['hint']}; wall {prof['wall_ms']:.0f} ms, layers {prof['layers_ms']:.0f} ms): "
            f"by module (ms) {groups}; by type {types}.",
        ]
    return "\n".join(head + lines) + "\n"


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
        out.append(
            f"fastest fp32 path: {k}, {ratio:.2f}x the fp32 floor ({r['floor_ms']:.0f} ms; target <= "
            f"{FP32_FLOOR_RATIO:g}x): {'met' if ratio <= FP32_FLOOR_RATIO else 'missed'}"
        )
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


def profiles(combos: dict, main_key: tuple, records: dict, frame, log) -> dict[str, dict]:
    """OpenVINO per-layer profiles: the main model's fp32 path and its best OpenVINO path (the
    recommended one, else bf16); each swept model's bf16 path (where the head's time shows)."""
    out = {}
    for key, (_, _, paths) in combos.items():
        ov_paths = {p.precision: p for p in paths if p.backend == "openvino"}
        if key == main_key:
            best = [p for p in ov_paths.values() if records[p.label]["recommended"]] or [ov_paths.get("bf16")]
            chosen = [ov_paths.get("fp32"), best[0]]
        else:
            chosen = [ov_paths.get("bf16")]
        for p in {c.label: c for c in chosen if c is not None}.values():
            h, w = p.size
            xin, _ = p.deploy.onnx.prepare(
                frame if frame.shape[:2] == (h, w) else sample_frames(1, h, w, seed=123)[0]
            )
            out[p.label] = prof = ov_profile(p.deploy, xin)
            log(f"profile {p.label}: {list(prof['by_module'].items())[:6]}")
    return out


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    started = time.perf_counter()
    from deploy_paths import physical_cores

    threads = args.threads or physical_cores()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    log = lambda s: print(s, flush=True)  # noqa: E731
    load0 = load_average()
    m = machine(threads)
    log(f"machine: {describe(m)}; load average {load0:.1f}")
    peaks = floors(args.floor_size, args.floor_reps)
    log("floors: " + ", ".join(f"{k} {v / 1e9:.0f} G/s" for k, v in peaks.items()))
    results: dict = {
        "machine": m,
        "size": [args.height, args.width],
        "runs": args.runs,
        "warmup": args.warmup,
        "pause": args.pause,
        "peaks": peaks,
        "peak_flops": peaks["fp32"],
        "paths": {},
        "notes": [],
    }
    if args.ckpt:
        from depthnet.models.pretrained import from_pretrained

        main_net = from_pretrained(args.ckpt)
        main_net.eval()
    else:
        main_net = build_model(args.model).eval()
    weights = "trained" if args.ckpt else "random"
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="deploy_bench_"))
    workdir.mkdir(parents=True, exist_ok=True)

    frame = sample_frames(1, args.height, args.width, seed=123, split="test")[0]
    built = []  # BenchPath
    glpn, note = (None, None) if args.no_glpn else glpn_reference()
    if glpn is not None:
        built.append(reference_path(BASELINE_PATH, glpn, frame, main_net))
        results["notes"].append(note)
    if args.reference_model:
        built.append(
            reference_path(
                f"{args.reference_model} eager", build_model(args.reference_model).eval(), frame, main_net
            )
        )
    combos = {}
    for spec, is_main in _combos(args, main_net, weights, workdir, log):
        paths, info = build_paths(spec, threads, log)
        combos[(spec.name, spec.size)] = (spec, info, paths)
        for p in paths:
            p.info["sweep"] = not is_main
        built += paths
    runners = {p.label: p.run for p in built}
    log(f"timing {len(runners)} paths round-robin: {args.warmup} warm-up + {args.runs} timed rounds")
    times = time_interleaved(runners, args.runs, args.warmup, args.pause)
    for p in built:
        results["paths"][p.label] = _record(p, times[p.label], peaks)
        log(f"{p.label}: median {results['paths'][p.label]['median_ms']:.1f} ms")
    results["reference"] = BASELINE_PATH if BASELINE_PATH in results["paths"] else None
    recommend(results["paths"])
    main_key = (args.model, (args.height, args.width))

    gs = None
    by_label = {p.label: p for p in built}
    best = next(
        (
            k
            for k, r in results["paths"].items()
            if r["recommended"] and (r["model"], tuple(r["size"])) == main_key
        ),
        None,
    )
    if args.gs_frames and best and by_label[best].deploy is not None:
        frames = list(SyntheticSource(args.gs_frames, args.height, args.width, seed=5))
        deploy = by_label[best].deploy
        gs = {"path": best}
        for mode, key in ((True, "pipelined"), (False, "sequential")):
            gs[key] = ground_station_rate(deploy, frames, mode)
            log(f"ground station {key}: {gs[key]}")
        results["ground_station"] = gs

    if args.profile:
        results["profiles"] = profiles(combos, main_key, results["paths"], frame, log)
    results["load_average"] = [load0, load_average()]
    results["bench_s"] = time.perf_counter() - started
    results["targets"] = targets(results, main_key, gs)
    table = tables(results, main_key)
    print("\n" + table)
    if args.out_md:
        Path(args.out_md).write_text(table)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
