#!/usr/bin/env python
"""Data-pipeline throughput on this machine, side by side with what training consumes.

    python bench/dataloader.py                 # ~1-2 minutes on 2 CPU cores
    python bench/dataloader.py --frames 32 --epochs 1 --model-steps 1   # quicker
    python bench/dataloader.py --no-model      # loaders only

Measures samples/s of

1. the NYU-layout training pipeline: a temporary BTS-layout folder (``sync/<scene>/rgb_*.jpg`` +
   ``sync_depth_*.png``, 480x640, written from synthetic frames) read through
   ``build_dataset(configs/data/nyu.yaml, "train")``: JPG + 16-bit PNG decode and the full
   augmentation (rotation, 448x576 crop, flip, colour, CutDepth), DataLoader ``num_workers`` 0, 1, 2;
2. the synthetic generator (`render_scene` at 480x640, and the ``synthetic`` training set);
3. one depthnet_b4 training step (forward + backward + AdamW, batch 2 x 448x576) if
   ``depthnet.models.build_model`` is available (skipped with ``--no-model``).

The per-core figure is samples/s divided by the processes doing the work (the main process for
num_workers=0, else the workers); for the synthetic renderer it is frames per CPU-second of the
process (process time), which a busy shared machine distorts less than wall time. Loader
measurements run with one torch thread per process, as DataLoader workers do: on a busy 2-core
machine torch's intra-op threads in the main process otherwise fight over the cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader

from depthnet.data import build_dataset
from depthnet.data.fixtures import write_bts_layout
from depthnet.runtime.cpu import detect
from depthnet.synthetic import frame_seed, render_scene, texture_bank

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchargs.py, also when loaded by path
from benchargs import count  # noqa: E402


def _loader_rate(dataset, workers: int, batch_size: int, epochs: int, seed: int = 0) -> float:
    """Samples/s over `epochs` passes, after one warm-up batch (worker start-up excluded)."""
    g = torch.Generator().manual_seed(seed)
    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=True,
        num_workers=workers,
        generator=g,
        persistent_workers=workers > 0,
        drop_last=True,
    )
    it = iter(loader)
    next(it)  # warm-up
    n, t0 = 0, time.perf_counter()
    for _ in range(epochs):
        for batch in it:
            n += batch["image"].shape[0]
        it = iter(loader)
    rate = n / (time.perf_counter() - t0)
    del it, loader
    return rate


def bench_nyu_layout(frames: int, workers: list[int], batch_size: int, epochs: int) -> list[tuple]:

    rows = []
    with tempfile.TemporaryDirectory(prefix="depthnet_bench_") as tmp:
        per_scene = 8
        scenes = [f"scene_{k:04d}" for k in range(max(1, frames // per_scene))]
        t0 = time.perf_counter()
        write_bts_layout(
            tmp, train_scenes=scenes, frames_per_scene=per_scene, test_types=("bathroom",), test_per_type=1
        )
        print(
            f"wrote {len(scenes) * per_scene} BTS-layout frames (480x640 JPG + uint16 PNG) in {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
        cfg = OmegaConf.merge(
            OmegaConf.load(REPO / "configs" / "data" / "nyu.yaml"),
            {"root": tmp, "train_list": "nyudepthv2_train_files_with_gt.txt", "val": {"fraction": 0.0}},
        )
        ds = build_dataset(cfg, "train")
        s = ds[0]
        assert s["image"].shape == (3, 448, 576), s["image"].shape
        aug = ds.augment
        for w in workers:
            rate = _loader_rate(ds, w, batch_size, epochs)
            rows.append(
                (
                    "NYU layout: decode JPG+PNG, rotate, crop 448x576, flip, colour, CutDepth",
                    w,
                    rate,
                    rate / max(1, w),
                )
            )
            print(f"  num_workers={w}: {rate:.1f} samples/s", flush=True)
        # decode only (no augmentation), main process: where the time goes
        ds.augment = None
        rate = _loader_rate(ds, 0, batch_size, epochs)
        rows.append(("NYU layout: decode only (480x640, no augmentation)", 0, rate, rate))
        ds.augment = aug
    return rows


def bench_synthetic(frames: int, repeats: int = 3) -> list[tuple]:

    texture_bank()
    for i in range(10):  # warm-up: workspace, caches and CPU clock settle over the first frames
        render_scene(frame_seed(1, "train", i), 480, 640)
    wall, cpu = [], []
    for _rep in range(repeats):  # median of `repeats` passes over the same frames
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(frames):
            render_scene(frame_seed(0, "train", i), 480, 640)
        wall.append(frames / (time.perf_counter() - t0))
        cpu.append(frames / (time.process_time() - c0))  # per CPU-second: robust to a busy machine
    render_rate, render_cpu_rate = float(np.median(wall)), float(np.median(cpu))
    print(
        f"  render_scene 480x640, {repeats} passes of {frames} frames: "
        + ", ".join(f"{r:.1f}" for r in wall)
        + " frames/s (wall)"
    )
    cfg = OmegaConf.merge(
        OmegaConf.load(REPO / "configs" / "data" / "synthetic.yaml"),
        {
            "height": 480,
            "width": 640,
            "num_train": frames,
            "augment": {"crop_height": 448, "crop_width": 576, "rotate_deg": 2.5, "cutdepth_p": 0.25},
        },
    )
    ds = build_dataset(cfg, "train")
    t0 = time.perf_counter()
    for i in range(frames):
        ds[i]
    ds_rate = frames / (time.perf_counter() - t0)
    return [
        (
            f"synthetic: render_scene 480x640 (uint8 RGB + depth + meta), median of {repeats}",
            0,
            render_rate,
            render_cpu_rate,
        ),
        ("synthetic: train set 480x640 -> tensors + full augmentation", 0, ds_rate, ds_rate),
    ]


def bench_model(
    steps: int, warmup: int = 0, batch: int = 2, height: int = 448, width: int = 576
) -> tuple | str:
    try:
        from depthnet.models import build_model
    except ImportError as exc:
        return f"skipped: depthnet.models.build_model not importable ({exc})"
    try:
        model = build_model("depthnet_b4")
    except Exception as exc:  # someone else's module: report, do not fail the loader bench
        return f"skipped: build_model('depthnet_b4') failed ({type(exc).__name__}: {exc})"
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-2)
    x = torch.randn(batch, 3, height, width)
    y = torch.rand(batch, 1, height, width) * 9 + 0.5

    def step():
        opt.zero_grad(set_to_none=True)
        pred = model(x)
        loss = torch.nn.functional.l1_loss(pred, y)
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    dt = (time.perf_counter() - t0) / steps
    return (
        f"depthnet_b4 train step: fwd+bwd+AdamW, batch {batch} x {height}x{width} ({dt:.1f} s/step)",
        "-",
        batch / dt,
        None,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--frames",
        type=count(8),
        default=64,
        help="BTS-layout frames to write and read, in scenes of 8 (default 64)",
    )
    p.add_argument("--epochs", type=count(1), default=2, help="passes over them per measurement (default 2)")
    p.add_argument("--batch-size", type=count(1), default=4)
    p.add_argument("--workers", type=count(0), nargs="+", default=[0, 1, 2])
    p.add_argument("--synthetic-frames", type=count(1), default=60)
    p.add_argument("--model-steps", type=count(1), default=1, help="timed depthnet_b4 steps (default 1)")
    p.add_argument(
        "--model-warmup",
        type=count(0),
        default=0,
        help="untimed steps first (default 0: a CPU step takes tens of seconds, its first-step overhead is small)",
    )
    p.add_argument("--no-model", action="store_true", help="skip the depthnet_b4 training step")
    args = p.parse_args(argv)
    written = args.frames // 8 * 8
    if args.batch_size > written:  # the loaders drop the last incomplete batch: nothing would be timed
        p.error(f"--batch-size {args.batch_size} is more than the {written} frames written (--frames)")

    t_start = time.perf_counter()
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU(s) visible, torch {torch.__version__} "
        f"(loaders: 1 thread per process; model step: {torch.get_num_threads()} intra-op threads)",
        flush=True,
    )
    print(f"cpu: {detect(import_torch=True).describe()}", flush=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # what every DataLoader worker uses
    rows = bench_nyu_layout(args.frames, args.workers, args.batch_size, args.epochs)
    rows += bench_synthetic(args.synthetic_frames)
    torch.set_num_threads(threads)
    model_row = None if args.no_model else bench_model(args.model_steps, args.model_warmup)

    print()
    print(f"{'pipeline':<76} {'workers':>7} {'samples/s':>10} {'per core':>9}")
    print("-" * 105)
    for name, w, rate, per_core in rows:
        print(f"{name:<76} {w!s:>7} {rate:>10.1f} {per_core:>9.1f}")
    if isinstance(model_row, tuple):
        name, w, rate, _ = model_row
        print(f"{name:<76} {w:>7} {rate:>10.2f} {'':>9}")
    elif model_row:
        print(f"depthnet_b4 train step: {model_row}")
    per_core = [r[3] for r in rows if r[0].startswith("NYU layout: decode JPG") and r[1] > 0]
    if isinstance(model_row, tuple) and per_core:
        need = model_row[2] / max(per_core)
        print(
            f"\nA depthnet_b4 step consumes {model_row[2]:.2f} samples/s here; one loader core delivers "
            f"{max(per_core):.1f}, so {max(1, int(np.ceil(need)))} worker(s) keep it fed on this machine."
        )
    print(f"(bench took {time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
