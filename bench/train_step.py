"""Training-step benchmark: images/s and peak memory of fwd + bwd + AdamW, side by side for
two networks (default depthnet_b4 vs glpdepth_b4) at the same batch and crop, in several
modes (fp32, activation checkpointing, bf16 autocast).

    python bench/train_step.py                           # batch 2 x 224x288, CPU, ~ minutes on 2 cores
    python bench/train_step.py --crop 448 576 --batch 10 --device cuda   # the paper's setting
    python bench/train_step.py --crop 448 576 --batch 10 --forecast-memory  # its memory, forecast on CPU

Each (model, mode) runs in a fresh subprocess so its peak memory is its own: on CPU the peak
resident set size during the timed steps minus the RSS before the first step (weights and
inputs already allocated; the AdamW state and activations are what the delta measures), on
CUDA ``torch.cuda.max_memory_allocated``. Prints a markdown table and the ratios. A child that
fails (an out-of-memory mode, a bad model name) has its error printed and its row marked
failed; the others still run, and the exit status is 1.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count, side  # noqa: E402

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


def measure(
    model_name: str, mode: str, batch: int, crop: tuple[int, int], steps: int, warmup: int, device: str
) -> dict:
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
    optim = build_optimizer(
        net,
        SimpleNamespace(
            name="adamw", lr=1e-4, weight_decay=1e-2, betas=(0.9, 0.999), eps=1e-8, encoder_lr_mult=1.0
        ),
    )  # no omegaconf: runs on a bare GPU image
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
    out = dict(
        model=model_name,
        mode=mode,
        batch=batch,
        crop=list(crop),
        steps=steps,
        params_m=count_parameters(net) / 1e6,
        seconds_per_step=seconds / steps,
        images_per_s=batch * steps / seconds,
        threads=torch.get_num_threads(),
    )
    if dev.type == "cuda":
        out["peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
        out["memory"] = "cuda max allocated"
    else:
        out["peak_mib"] = peak_rss_mib() - rss0
        out["memory"] = "peak RSS - RSS before the first step"
    return out


def saved_activation_bytes(model_name: str, mode: str, batch: int, crop: tuple[int, int]) -> dict:
    """Bytes autograd keeps from the forward pass for the backward (one training forward on CPU).

    Counted with `torch.autograd.graph.saved_tensors_hooks`, once per distinct storage, leaving
    out the parameters (those are in the training state). Under bf16 autocast this includes the
    bf16 weight copies autocast makes. With activation checkpointing only what the checkpointed
    blocks keep (their inputs) is seen; each block's activations come back for a moment during
    its recomputation in the backward pass. This is the part of a training step's memory that
    grows with the batch; the rest is the training state, 16 bytes per parameter in fp32 with
    AdamW (weights, gradients, exp_avg, exp_avg_sq).
    """
    import torch

    from depthnet.inference import model_input
    from depthnet.models import build_model

    torch.manual_seed(0)
    spec = MODES[mode]
    net = build_model(model_name).train()
    net.set_grad_checkpointing(spec["grad_checkpointing"])
    param_storages = {p.untyped_storage().data_ptr() for p in net.parameters()}
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        if storage.data_ptr() not in param_storages:
            seen[storage.data_ptr()] = storage.nbytes()
        return t

    dtype = torch.bfloat16 if spec["precision"] == "bf16" else None
    images = torch.rand(batch, 3, *crop)
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        with torch.autocast("cpu", dtype=dtype, enabled=dtype is not None):
            pred = net(model_input(images, net))
    params = sum(p.numel() for p in net.parameters())
    del pred
    return dict(
        model=model_name,
        mode=mode,
        batch=batch,
        crop=list(crop),
        saved_bytes=sum(seen.values()),
        state_bytes=16 * params,
    )


def memory_forecast(models, modes, batch: int, crop: tuple[int, int]) -> list[dict]:
    """Forecast of a training step's memory at ``batch`` from CPU forwards at batch 1 and 2:
    saved(b) = fixed + b x per_sample (``fixed``: what does not grow with the batch, e.g. the
    bf16 weight copies of autocast), forecast = training state + saved(batch). A lower bound for
    the CUDA peak: kernel workspaces, the gradient of the largest activation and, with
    checkpointing, one block's recomputed activations come on top."""
    rows = []
    for mode in modes:
        for model_name in models:
            one = saved_activation_bytes(model_name, mode, 1, crop)
            two = saved_activation_bytes(model_name, mode, 2, crop)
            per_sample = two["saved_bytes"] - one["saved_bytes"]
            fixed = one["saved_bytes"] - per_sample
            rows.append(
                dict(
                    model=model_name,
                    mode=mode,
                    crop=list(crop),
                    target_batch=batch,
                    state_bytes=one["state_bytes"],
                    fixed_bytes=fixed,
                    per_sample_bytes=per_sample,
                    forecast_bytes=one["state_bytes"] + fixed + batch * per_sample,
                )
            )
    return rows


CHILD_TAIL_LINES = 25  # of a failed child's standard error, shown


def run_child(cmd: list[str], what: str) -> dict | None:
    """One (model, mode) measurement in a fresh process; its result, or None after printing why it failed."""
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode == 0:
        try:
            return json.loads(out.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            reason = f"no result line in its output:\n{out.stdout[-2000:]}"
    else:
        tail = "\n".join(out.stderr.strip().splitlines()[-CHILD_TAIL_LINES:])
        reason = f"exit status {out.returncode}:\n{tail}"
    print(f"  {what}: FAILED, {reason}", file=sys.stderr)
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=["depthnet_b4", "glpdepth_b4"])
    p.add_argument("--modes", nargs="+", default=["fp32", "fp32+ckpt", "bf16"], choices=list(MODES))
    p.add_argument("--batch", type=count(1), default=2)
    p.add_argument("--crop", type=side(32), nargs=2, default=[224, 288], metavar=("H", "W"))
    p.add_argument("--steps", type=count(1), default=3, help="timed steps")
    p.add_argument(
        "--warmup", type=count(0), default=1, help="untimed steps first (allocates the AdamW state)"
    )
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument(
        "--forecast-memory",
        action="store_true",
        help="no timing: forecast the memory of a step at --batch x --crop from the activations one "
        "CPU forward keeps for the backward (training state + batch x per-sample activations)",
    )
    p.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args._child:
        model_name, mode = args._child.split(",")
        print(
            json.dumps(
                measure(model_name, mode, args.batch, tuple(args.crop), args.steps, args.warmup, args.device)
            )
        )
        return 0

    if args.forecast_memory:
        rows = memory_forecast(args.models, args.modes, args.batch, tuple(args.crop))
        h, w = args.crop
        gib = 2.0**30
        print(
            f"\nMemory forecast of a training step at batch {args.batch} x {h}x{w}, from the tensors CPU forwards at "
            "batch 1 and 2 keep for the backward (a lower bound for CUDA max allocated: workspaces and transient "
            "gradients come on top)\n"
        )
        print(
            "| model | mode | training state (GiB) | saved, fixed (GiB) | saved per sample (GiB) | forecast (GiB) |"
        )
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['model']} | {r['mode']} | {r['state_bytes'] / gib:.2f} | {r['fixed_bytes'] / gib:.2f} | "
                f"{r['per_sample_bytes'] / gib:.3f} | {r['forecast_bytes'] / gib:.1f} |"
            )
        if args.json:
            write_json(args.json, rows)
        return 0

    results, failed = [], []
    for mode in args.modes:
        for model_name in args.models:
            cmd = [
                sys.executable,
                __file__,
                "--_child",
                f"{model_name},{mode}",
                "--batch",
                str(args.batch),
                "--crop",
                *map(str, args.crop),
                "--steps",
                str(args.steps),
                "--warmup",
                str(args.warmup),
                "--device",
                args.device,
            ]
            r = run_child(cmd, f"{model_name} {mode}")
            if r is None:
                failed.append(f"{model_name} {mode}")
                continue
            results.append(r)
            print(
                f"  {model_name:12s} {mode:10s} {r['images_per_s']:7.2f} img/s  {r['peak_mib']:8.0f} MiB",
                file=sys.stderr,
            )

    if not results:
        print(f"error: every measurement failed ({', '.join(failed)}); see above", file=sys.stderr)
        return 1
    h, w = args.crop
    print(
        f"\nTraining step (fwd + bwd + AdamW), batch {args.batch} x {h}x{w}, {args.device}, "
        f"{results[0]['threads']} threads, {args.steps} timed steps after {args.warmup} warm-up"
    )
    print(f"memory: {results[0]['memory']}\n")
    print("| model | mode | params (M) | s/step | images/s | peak memory (MiB) |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['model']} | {r['mode']} | {r['params_m']:.1f} | {r['seconds_per_step']:.2f} | "
            f"{r['images_per_s']:.2f} | {r['peak_mib']:.0f} |"
        )
    for what in failed:
        print(f"| {what.split()[0]} | {what.split()[1]} | failed (see the error above) | | | |")
    by = {(r["model"], r["mode"]): r for r in results}
    print()
    if len(args.models) == 2:
        a, b = args.models
        for mode in args.modes:
            if (a, mode) not in by or (b, mode) not in by:
                continue
            ra, rb = by[(a, mode)], by[(b, mode)]
            print(
                f"{mode}: {a}/{b} speed {ra['images_per_s'] / rb['images_per_s']:.2f}x, "
                f"memory {ra['peak_mib'] / rb['peak_mib']:.2f}x"
            )
    for m in args.models:
        base = by.get((m, "fp32"))
        if base is None:
            continue
        for mode in args.modes:
            if mode != "fp32" and (m, mode) in by:
                r = by[(m, mode)]
                print(
                    f"{m} {mode}/fp32: speed {r['images_per_s'] / base['images_per_s']:.2f}x, "
                    f"memory {r['peak_mib'] / base['peak_mib']:.2f}x"
                )
    if args.json:
        write_json(args.json, results)
    return 1 if failed else 0


def write_json(path: str, rows: list[dict]) -> None:
    """The rows with the CPU's features (`depthnet.runtime.cpu.detect`), as every bench JSON has."""
    from depthnet.runtime.cpu import detect

    with open(path, "w") as f:
        json.dump({"cpu_features": detect(import_torch=True).to_dict(), "rows": rows}, f, indent=2)


if __name__ == "__main__":
    sys.exit(main())
