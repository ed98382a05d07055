"""Forward latency and FLOPs of depthnet_b4 vs the GLPDepth architecture, side by side.

    python bench/forward.py [--height 480 --width 640 --runs 5 --warmup 1 --threads N]

Batch 1, fp32, eager PyTorch on CPU (or --device cuda). The reference is transformers'
GLPN-B4 (the published GLPDepth architecture) when transformers is installed; our own
glpdepth_b4 is measured too. Prints medians and ratios measured in the same run (never
compare absolute times across runs: these machines are noisy).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from depthnet.models import build_model, count_flops, count_parameters
from depthnet.models.reference import glpn_b4
from depthnet.runtime.cpu import detect

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count, side  # noqa: E402


def latency(model, x, runs: int, warmup: int) -> list[float]:
    times = []
    with torch.no_grad():
        for i in range(warmup + runs):
            if x.is_cuda:
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            model(x)
            if x.is_cuda:
                torch.cuda.synchronize()
            if i >= warmup:
                times.append(time.perf_counter() - t0)
    return times


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--height", type=side(32), default=480)
    ap.add_argument("--width", type=side(32), default=640)
    ap.add_argument("--runs", type=count(1), default=5)
    ap.add_argument("--warmup", type=count(0), default=1)
    ap.add_argument(
        "--threads", type=count(1), default=None, help="torch intra-op threads (default: torch's choice)"
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--models", nargs="+", default=["depthnet_b4", "glpdepth_b4", "glpn_b4"])
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"cpu: {detect(import_torch=True).describe()}", flush=True)
    torch.manual_seed(0)
    x = torch.randn(1, 3, args.height, args.width, device=args.device)
    rows = []
    for name in args.models:
        model = glpn_b4() if name == "glpn_b4" else build_model(name)
        if model is None:
            print(f"{name}: skipped (transformers not installed)")
            continue
        model = model.to(args.device).eval()
        t = latency(model, x, args.runs, args.warmup)
        rows.append(
            dict(
                name=name,
                params=count_parameters(model),
                flops=count_flops(model, x),
                median=statistics.median(t),
                times=t,
            )
        )
        print(f"{name}: median {rows[-1]['median'] * 1e3:.0f} ms over {args.runs} runs", flush=True)
    ref = next((r for r in rows if r["name"] == "glpn_b4"), None) or next(
        (r for r in rows if r["name"] == "glpdepth_b4"), rows[0]
    )
    print(
        f"\nforward, batch 1, {args.height}x{args.width}, fp32, {args.device}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; reference = {ref['name']}"
    )
    print(
        f"| model | params | GFLOPs | median ms | min ms | latency / {ref['name']} | GFLOPs / {ref['name']} |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['name']} | {r['params'] / 1e6:.2f}M | {r['flops'] / 1e9:.1f} | {r['median'] * 1e3:.0f} | {min(r['times']) * 1e3:.0f} "
            f"| {r['median'] / ref['median']:.2f} | {r['flops'] / ref['flops']:.2f} |"
        )


if __name__ == "__main__":
    main()
