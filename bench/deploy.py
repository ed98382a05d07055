"""Deployment latency of depthnet on this CPU, every path side by side in one run, against
transformers' GLPN-B4 in eager PyTorch and the machine's FLOP floors.

    python bench/deploy.py [--ckpt CKPT] [--runs 3] [--json FILE] [--out-md FILE]
    python bench/deploy.py --quick [--ckpt CKPT]       (meant to take at most 3 minutes on 2 idle AVX2 cores)
    python bench/deploy.py --sweep [--sweep-models depthnet_b0,depthnet_b2,depthnet_b4]
        [--sweep-sizes 480x640,240x320] [--sweep-decoder-widths 64]

``--quick``: depthnet_b0 and depthnet_b4 at 480x640, the fp32 paths (PyTorch eager, ONNX
Runtime, OpenVINO), the int8 paths (NNCF through OpenVINO on both, ORT static QDQ on
depthnet_b0), the path ``auto`` picks on this CPU, and GLPN-B4 eager; the int8 models are
quantised in the background while the float paths are built; 2 timed rounds (each path's
error measurement at build time is its warm-up), no ground-station check, a profile only
where int8 misses its target (any option given on the command line still counts). ``--ckpt`` puts a trained checkpoint in
place of the model of its name (``--model``, or the swept model of that name with the
checkpoint's own decoder width), so its int8 errors are those of trained weights: ``--quick
--ckpt runs/quickstart/train/checkpoints/best.pt`` times depthnet_b4's paths on its
architecture (random weights) and measures the int8 error on the quickstart's depthnet_b0. Paths in a precision this CPU only emulates (bf16 without
AMX-BF16 / AVX512-BF16, fp16 without AVX512-FP16) are skipped, with a note, unless ``--all``.
Every stage prints a progress line with the time since the start and the load average.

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

The floors are measured each run (bench/floors.py): n x n matmuls in fp32, bf16 and int8 in
PyTorch and in OpenVINO, n grown until one takes about ``--floor-max-s`` / 8 (at most
``--floor-size``), the best of up to ``--floor-reps`` within a second and a half; the floor of
a precision is the faster runtime's, printed beside the physical peak of the CPU's report
(vector lanes x 2 x FMA units x cores x clock, `depthnet.runtime.cpu`). fp16 paths are held to
the bf16 peak. The CPU's features (`depthnet.runtime.cpu.detect`) are in ``machine.cpu_features``
of the JSON. Targets (reported, not asserted; depthnet_b4 at 480x640):

* the best path with abs rel vs fp32 <= 1 % is >= 8x faster than GLPN-B4 eager (stretch 12x);
* the fastest fp32 path is within 1.3x of the fp32 floor;
* the ground station, pipelined, publishes at >= 0.95 x 1 / inference time of that best path
  (``--gs-frames`` frames from memory: a stream faster than the model);
* int8 (issue 21): the fastest int8 path with abs rel <= 1 % is >= 1.5x faster than the fastest
  fp32 path (on a CPU with native bf16 and int8 dot products: than the fastest bf16 path).

Where a target is missed, the OpenVINO per-layer profile (``--profile``, on by default) of the
best OpenVINO path and of OpenVINO fp32 says where the time goes; where the int8 target is
missed (also with --quick, unless --no-profile), that of OpenVINO int8 beside the float path it
was held to. Every path is built first,
then timed round-robin (one call of each path per round, ``--pause`` s idle before each call so
no thread pool still spins from the path before), so all paths share the background load of
these shared machines: compare timings only within one run. The load average at the start and
the end is recorded.
"""

from __future__ import annotations

import argparse
import atexit
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from depthnet.export.exporter import export_onnx
from depthnet.export.variants import sample_frames, time_interleaved
from depthnet.models import build_model
from depthnet.station.sources import SyntheticSource

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count, seconds, side  # noqa: E402
from deploy_paths import (  # noqa: E402
    ComboBuild,
    ComboSpec,
    describe,
    floor_ms,
    ground_station_rate,
    load_average,
    machine,
    ov_profile,
    quarter_head,
    reference_path,
    sizes_of,
)
from deploy_report import mark_auto, recommend, tables, targets  # noqa: E402, F401  (recommend: tests)
from floors import describe_floors, measure_floors  # noqa: E402
from int8_jobs import Quantiser  # noqa: E402

BASELINE_PATH = "transformers GLPN-B4 eager"
#: what --quick sets, unless the option is on the command line
QUICK = {
    "model": "depthnet_b4",
    "height": 480,
    "width": 640,
    "sweep": True,
    "sweep_models": "depthnet_b0",
    "sweep_sizes": None,  # the main size
    "sweep_heads": "full",
    "sweep_decoder_widths": "64",
    "precisions": "",  # depthnet_b4: ONNX Runtime fp32 only (its static QDQ is ~1 min of graph passes)
    "sweep_precisions": "int8_static",
    "torch_precisions": "",
    "ov_precisions": "fp32,int8",
    "reference_model": "",
    "runs": 2,
    "warmup": 0,  # each path ran once when it was built (its error measurement): that was its warm-up
    "pause": 0.3,
    "calibration_frames": 2,
    "eval_frames": 1,
    "gs_frames": 0,
    "profile": None,  # only the int8 profile, where int8 misses its target
    "floor_max_s": 0.3,
}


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
    p.add_argument(
        "--ckpt",
        help="a trained depthnet checkpoint: it replaces the (random) model of its name, --model or a "
        "swept one; without --model (and --quick) it sets --model",
    )
    p.add_argument(
        "--precisions",
        default="fp16,int8_dynamic_matmul,int8_static",
        help="reduced-precision ONNX Runtime paths: fp16, fp16_head32, int8_dynamic, int8_dynamic_matmul, "
        "int8_static (int8_dynamic: ~5x slower than fp32 on CPU, ConvInteger)",
    )
    p.add_argument(
        "--sweep-precisions",
        default=None,
        help="reduced-precision ONNX Runtime paths of the swept models (default: --precisions)",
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
    p.add_argument(
        "--trained-eval-frames", type=count(1), default=8,
        help="synthetic frames for the error vs fp32 of a trained (--ckpt) model: the error that decides int8",
    )  # fmt: skip
    p.add_argument("--floor-size", type=count(256), default=4096, help="largest n of the n x n floor matmuls")
    p.add_argument(
        "--floor-reps", type=count(1), default=5, help="at most this many matmuls per floor (the best counts)"
    )
    p.add_argument(
        "--floor-max-s",
        type=seconds,
        default=0.5,
        help="seconds one floor matmul may take (n grows up to it)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="the short run of the module docstring (meant for <= 3 min on 2 idle AVX2 cores)",
    )
    p.add_argument(
        "--all",
        action="store_true",
        help="also the precisions this CPU only emulates (bf16 without native support)",
    )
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


def load_trained(args):
    """The network of ``--ckpt`` (None without), checked against the models of the run.

    The checkpoint stands in for the model of its name: ``--model`` (which it sets when
    ``--model`` is not given, outside --quick), else the swept model of that name (with its own
    decoder width: the quickstart's depthnet_b0 has 32). A checkpoint of neither is refused,
    naming both options."""
    if not args.ckpt:
        return None
    from depthnet.models.pretrained import from_pretrained

    path = Path(args.ckpt)
    if not path.exists():
        raise SystemExit(f"--ckpt {path}: no such file or folder")
    try:
        net = from_pretrained(path).eval()
    except ValueError as e:
        raise SystemExit(f"--ckpt {path}: {e}") from None
    name = net.config.name
    swept = csv(args.sweep_models) if args.sweep else []
    if name != args.model and name not in swept:
        if not args.model_given:
            args.model = name
        else:
            raise SystemExit(
                f"--ckpt {path} holds a {name} network: neither --model ({args.model}) nor one of "
                f"--sweep-models ({', '.join(swept) or 'no --sweep'})"
            )
    return net


def _combos(args, main_net, weights, workdir, log, trained=None):
    """(spec, is the main combo) for the main model at the main size, then the sweep's; a
    trained network (``--ckpt``) of a swept model replaces that model's random ones."""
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
    trained_frames = max(args.eval_frames, args.trained_eval_frames)
    main_spec = ComboSpec(
        args.model,
        main_net,
        main_size,
        weights,
        onnx_for(f"{args.model}_full", main_width, main_net),
        **common,
    )
    if weights == "trained":
        main_spec.eval_frames = trained_frames
    yield main_spec, True
    if not args.sweep:
        return
    for name in csv(args.sweep_models):
        stand_in = trained is not None and trained.config.name == name and name != args.model
        widths = (
            [trained.config.decoder_channels]
            if stand_in
            else [int(v) for v in csv(args.sweep_decoder_widths)]
        )
        for width in widths:
            if stand_in:
                net, w = trained, "trained"
            elif name == args.model and width == main_width:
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
                    if w == "trained":
                        spec.eval_frames = trained_frames
                    if args.sweep_precisions is not None:
                        spec.ort_precisions = ["fp32", *csv(args.sweep_precisions)]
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


def profiles(combos: dict, main_key: tuple, records: dict, frame, log, full=True, int8_versus=None) -> dict:
    """OpenVINO per-layer profiles. ``full``: the main model's fp32 path and its best OpenVINO
    path (the recommended one, else bf16), each swept model's bf16 path (where the head's time
    shows). ``int8_versus`` (fp32 | bf16, where the int8 target was missed): the main model's
    OpenVINO int8 path and its OpenVINO path of that precision, layer type against layer type."""
    out = {}
    for key, (_, _, paths) in combos.items():
        ov_paths = {p.precision: p for p in paths if p.backend == "openvino"}
        chosen = []
        if key == main_key:
            if full:
                best = [p for p in ov_paths.values() if records[p.label]["recommended"]] or [
                    ov_paths.get("bf16")
                ]
                chosen += [ov_paths.get("fp32"), best[0]]
            if int8_versus:
                chosen += [ov_paths.get("int8"), ov_paths.get(int8_versus)]
        elif full:
            chosen = [ov_paths.get("bf16")]
        for p in {c.label: c for c in chosen if c is not None}.values():
            h, w = p.size
            xin, _ = p.deploy.onnx.prepare(
                frame if frame.shape[:2] == (h, w) else sample_frames(1, h, w, seed=123)[0]
            )
            out[p.label] = prof = ov_profile(p.deploy, xin)
            log(f"profile {p.label}: {list(prof['by_module'].items())[:6]}")
    return out


def int8_missed(results: dict, main_key: tuple) -> str | None:
    """The precision the int8 target compares with (fp32 | bf16) when the target was missed, else None."""
    line = next((t for t in targets(results, main_key, None) if t.startswith("int8 target")), "")
    if not line.endswith("missed"):
        return None
    return "bf16" if "fastest bf16 path" in line else "fp32"


def parse(argv=None) -> argparse.Namespace:
    """The options, with `QUICK`'s values for those --quick sets and the command line does not."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quick:
        given = {
            a.dest
            for a in parser._actions
            for opt in a.option_strings
            if any(t == opt or t.startswith(opt + "=") for t in argv)
        }
        for key, value in QUICK.items():
            if key not in given:
                setattr(args, key, value)
        if args.sweep_sizes is None:
            args.sweep_sizes = [(args.height, args.width)]
        args.model_given = True  # --quick names its models
    else:
        args.model_given = any(t == "--model" or t.startswith("--model=") for t in argv)
    return args


def skip_emulated(args, features, notes: list[str]) -> None:
    """Drop the precisions this CPU only emulates from the path lists (unless --all), with a note."""
    if args.all:
        return
    lists = {
        "torch_precisions": "PyTorch",
        "precisions": "ONNX Runtime",
        "sweep_precisions": "ONNX Runtime (sweep)",
        "ov_precisions": "OpenVINO",
    }
    for key, runtime in lists.items():
        if getattr(args, key) is None:
            continue
        kept = []
        for precision in csv(getattr(args, key)):
            lacking = features.lacks(precision.split("_")[0])
            if lacking:
                notes.append(
                    f"{runtime} {precision} skipped: this CPU has no {lacking} (emulated; --all runs it)"
                )
            else:
                kept.append(precision)
        setattr(args, key, ",".join(kept))


def add_auto_path(args, features, notes: list[str]):
    """The float path `auto` picks for an exported model here (OpenVINO bf16 or fp32, or ONNX
    Runtime fp32), added to the OpenVINO list when missing; returns the `Choice`."""
    from depthnet.runtime.auto import installed_backends
    from depthnet.runtime.cpu import choose

    c = choose(features, installed_backends(), "onnx")
    if c.backend == "openvino" and c.precision not in csv(args.ov_precisions):
        args.ov_precisions = ",".join([*csv(args.ov_precisions), c.precision])
    notes.append(f"auto on this CPU without a measured int8 variant: {c.backend} {c.precision} ({c.reason})")
    return c


def main(argv=None) -> int:
    args = parse(argv)
    trained = load_trained(args)  # a bad --ckpt stops the run before any work
    started = time.perf_counter()
    from deploy_paths import physical_cores

    from depthnet.runtime.cpu import detect

    threads = args.threads or physical_cores()
    torch.set_num_threads(threads)
    torch.manual_seed(0)

    def log(s: str) -> None:
        print(f"[{time.perf_counter() - started:6.1f} s, load {load_average():.1f}] {s}", flush=True)

    load0 = load_average()
    m = machine(threads)
    features = detect(import_torch=True)
    log(f"machine: {describe(m)}; load average {load0:.1f}")
    log(f"cpu: {features.describe()}")
    notes: list[str] = []
    skip_emulated(args, features, notes)
    auto_choice = add_auto_path(args, features, notes) if args.quick else None
    for n in notes:
        log(n)
    log("stage 1/5: matmul floors")
    fl = measure_floors(
        features,
        threads,
        max_s=args.floor_max_s,
        max_n=args.floor_size,
        max_reps=args.floor_reps,
        include_emulated=args.all,
        log=log,
    )
    peaks = fl["peaks"]
    notes += fl["notes"]
    log("floors: " + describe_floors(fl))
    results: dict = {
        "machine": m,
        "size": [args.height, args.width],
        "runs": args.runs,
        "warmup": args.warmup,
        "pause": args.pause,
        "quick": args.quick,
        "peaks": peaks,
        "peak_flops": peaks.get("fp32"),
        "floors": fl,
        "auto": None if auto_choice is None else auto_choice._asdict(),
        "paths": {},
        "notes": notes,
    }
    log("stage 2/5: models, exports and paths")
    if trained is not None and trained.config.name == args.model:
        main_net, weights = trained, "trained"
    else:
        main_net, weights = build_model(args.model).eval(), "random"
    if args.workdir:
        workdir = Path(args.workdir)
    else:  # hundreds of MB of ONNX and IR files at depthnet_b4: gone when the bench ends
        workdir = Path(tempfile.mkdtemp(prefix="deploy_bench_"))
        atexit.register(shutil.rmtree, workdir, ignore_errors=True)
    workdir.mkdir(parents=True, exist_ok=True)

    frame = sample_frames(1, args.height, args.width, seed=123, split="test")[0]
    built = []  # BenchPath: the references of other architectures first, then each combo's
    combos = {}
    quantiser = Quantiser(jobs=2)  # int8 models quantised while the float paths are built
    try:
        builds = []
        for spec, is_main in _combos(args, main_net, weights, workdir, log, trained):
            builds.append((ComboBuild(spec, threads, log), is_main))
            builds[-1][0].start(quantiser)
        glpn, note = (None, None) if args.no_glpn else glpn_reference()
        if glpn is not None:
            built.append(reference_path(BASELINE_PATH, glpn, frame, main_net))
            results["notes"].append(note)
        if args.reference_model:
            net = build_model(args.reference_model).eval()
            built.append(reference_path(f"{args.reference_model} eager", net, frame, main_net))
        for build, _ in builds:
            build.floats()
        for build, is_main in builds:
            build.int8(quantiser)
            spec = build.spec
            combos[(spec.name, spec.size)] = (spec, build.info, build.paths)
            for p in build.paths:
                p.info["sweep"] = not is_main
            built += build.paths
    finally:
        quantiser.close()
    runners = {p.label: p.run for p in built}
    log(
        f"stage 3/5: timing {len(runners)} paths round-robin: {args.warmup} warm-up + {args.runs} timed rounds"
    )
    times = time_interleaved(runners, args.runs, args.warmup, args.pause, log=log)
    for p in built:
        results["paths"][p.label] = _record(p, times[p.label], peaks)
        log(f"{p.label}: median {results['paths'][p.label]['median_ms']:.1f} ms")
    results["reference"] = BASELINE_PATH if BASELINE_PATH in results["paths"] else None
    recommend(results["paths"])
    mark_auto(results["paths"], features)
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
    log("stage 4/5: ground-station check" + ("" if args.gs_frames else " (skipped: --gs-frames 0)"))
    if args.gs_frames and best and by_label[best].deploy is not None:
        frames = list(SyntheticSource(args.gs_frames, args.height, args.width, seed=5))
        deploy = by_label[best].deploy
        gs = {"path": best}
        for mode, key in ((True, "pipelined"), (False, "sequential")):
            gs[key] = ground_station_rate(deploy, frames, mode)
            log(f"ground station {key}: {gs[key]}")
        results["ground_station"] = gs

    versus = None if args.profile is False else int8_missed(results, main_key)
    what = (
        ""
        if args.profile
        else " (skipped: --no-profile)"
        if args.profile is False
        else " (only if int8 misses its target)"
    )
    log(
        "stage 5/5: OpenVINO per-layer profiles"
        + what
        + (f": int8 missed, profiled against {versus}" if versus else "")
    )
    if args.profile or versus:
        results["profiles"] = profiles(
            combos, main_key, results["paths"], frame, log, full=bool(args.profile), int8_versus=versus
        )
    results["load_average"] = [load0, load_average()]
    results["bench_s"] = time.perf_counter() - started
    results["targets"] = targets(results, main_key, gs)
    table = tables(results, main_key)
    log(f"done in {results['bench_s']:.0f} s")
    print("\n" + table)
    if args.out_md:
        Path(args.out_md).write_text(table)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
