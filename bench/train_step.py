"""Training-step benchmark: images/s and peak memory of fwd + bwd + AdamW, side by side for
two networks (default depthnet_b4 vs glpdepth_b4) at the same batch and crop, in several
modes (fp32, activation checkpointing, bf16 autocast).

    python bench/train_step.py                           # batch 2 x 224x288, CPU, ~ minutes on 2 cores
    python bench/train_step.py --crop 448 576 --batch 10 --device cuda   # the paper's setting

Each (model, mode) runs in a fresh subprocess so its peak memory is its own: on CPU the peak
resident set size during the timed steps minus the RSS before the first step (weights and
inputs already allocated; the AdamW state and activations are what the delta measures), on
CUDA ``torch.cuda.max_memory_allocated``. Prints a markdown table and the ratios.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

MODES = {
    "fp32": dict(precision="32", grad_checkpointing=False),
    "fp32+ckpt": dict(precision="32", grad_checkpointing=True),
    "bf16": dict(precision="bf16", grad_checkpointing=False),
    "bf16+ckpt": dict(precision="bf16", grad_checkpointing=True),
}


def current_rss_mib() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(model_name: str, mode: str, batch: int, crop: tuple[int, int], steps: int, warmup: int, device: str) -> dict:
    """Run in the child process: time `steps` training steps after `warmup` ones."""
    from types import SimpleNamespace

    import torch

    from depthnet.inference import model_input
    from depthnet.losses import SILogLoss
    from depthnet.models import build_model, count_parameters
    from depthnet.training.optim import build_optimizer

    torch.manual_seed(0)
    spec = MODES[mode]
    dev = torch.device(device)
    net = build_model(model_name).to(dev).train()
    net.set_grad_checkpointing(spec["grad_checkpointing"])
    optim = build_optimizer(net, SimpleNamespace(name="adamw", lr=1e-4, weight_decay=1e-2, betas=(0.9, 0.999),
                                                 eps=1e-8, encoder_lr_mult=1.0))  # no omegaconf: runs on a bare GPU image
    loss_fn = SILogLoss.from_preset("paper")
    h, w = crop
    images = torch.rand(batch, 3, h, w, device=dev)
    depth = torch.rand(batch, 1, h, w, device=dev) * 9 + 0.5
    dtype = torch.bfloat16 if spec["precision"] == "bf16" else None

    def step() -> None:
        with torch.autocast(dev.type, dtype=dtype, enabled=dtype is not None):
            pred = net(model_input(images, net))
        loss = loss_fn(pred, depth)
        loss.backward()
        optim.step()
        optim.zero_grad(set_to_none=True)

    rss0 = current_rss_mib()
    for _ in range(warmup):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t0
    out = dict(model=model_name, mode=mode, batch=batch, crop=list(crop), steps=steps, params_m=count_parameters(net) / 1e6,
               seconds_per_step=seconds / steps, images_per_s=batch * steps / seconds, threads=torch.get_num_threads())
    if dev.type == "cuda":
        out["peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
        out["memory"] = "cuda max allocated"
    else:
        out["peak_mib"] = peak_rss_mib() - rss0
        out["memory"] = "peak RSS - RSS before the first step"
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=["depthnet_b4", "glpdepth_b4"])
    p.add_argument("--modes", nargs="+", default=["fp32", "fp32+ckpt", "bf16"], choices=list(MODES))
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--crop", type=int, nargs=2, default=[224, 288], metavar=("H", "W"))
    p.add_argument("--steps", type=int, default=3, help="timed steps")
    p.add_argument("--warmup", type=int, default=1, help="untimed steps first (allocates the AdamW state)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()

    if args._child:
        model_name, mode = args._child.split(",")
        print(json.dumps(measure(model_name, mode, args.batch, tuple(args.crop), args.steps, args.warmup, args.device)))
        return

    results = []
    for mode in args.modes:
        for model_name in args.models:
            cmd = [sys.executable, __file__, "--_child", f"{model_name},{mode}", "--batch", str(args.batch),
                   "--crop", *map(str, args.crop), "--steps", str(args.steps), "--warmup", str(args.warmup),
                   "--device", args.device]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            results.append(r)
            print(f"  {model_name:12s} {mode:10s} {r['images_per_s']:7.2f} img/s  {r['peak_mib']:8.0f} MiB", file=sys.stderr)

    h, w = args.crop
    print(f"\nTraining step (fwd + bwd + AdamW), batch {args.batch} x {h}x{w}, {args.device}, "
          f"{results[0]['threads']} threads, {args.steps} timed steps after {args.warmup} warm-up")
    print(f"memory: {results[0]['memory']}\n")
    print("| model | mode | params (M) | s/step | images/s | peak memory (MiB) |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['model']} | {r['mode']} | {r['params_m']:.1f} | {r['seconds_per_step']:.2f} | "
              f"{r['images_per_s']:.2f} | {r['peak_mib']:.0f} |")
    by = {(r["model"], r["mode"]): r for r in results}
    print()
    if len(args.models) == 2:
        a, b = args.models
        for mode in args.modes:
            ra, rb = by[(a, mode)], by[(b, mode)]
            print(f"{mode}: {a}/{b} speed {ra['images_per_s'] / rb['images_per_s']:.2f}x, "
                  f"memory {ra['peak_mib'] / rb['peak_mib']:.2f}x")
    for m in args.models:
        base = by.get((m, "fp32"))
        if base is None:
            continue
        for mode in args.modes:
            if mode != "fp32":
                r = by[(m, mode)]
                print(f"{m} {mode}/fp32: speed {r['images_per_s'] / base['images_per_s']:.2f}x, "
                      f"memory {r['peak_mib'] / base['peak_mib']:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
