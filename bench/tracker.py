"""The tracker's cost per frame: `ByteTracker.update` for 1, 5 and 20 boxes.

    python bench/tracker.py [--boxes 1 5 20] [--frames 300] [--runs 5] [--json FILE]

Each run feeds the tracker ``--frames`` frames of N people (640x480 boxes of 60-200 px height
walking at 1-6 px a frame in random directions, bouncing at the frame's edges, the corners
jittered by 2 px, scores 0.3-0.95 so both association rounds work, a box missed now and then),
once without the frame (IoU only) and once with a 480x640 frame (the appearance descriptors: the
torso histograms of every box and the Bhattacharyya gates). The time is the wall time of
``update`` alone (the scene is made beforehand), per frame; the report gives the median over the
runs of each run's mean, and the p99 of all frames. Prints the CPU, the load average and the
assignment solver (scipy's or the module's own).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/, also when loaded by path
from benchargs import count  # noqa: E402
from deploy_paths import cpu_name, host_record  # noqa: E402

from depthnet.follow import tracker as trk  # noqa: E402
from depthnet.follow.types import Detection  # noqa: E402
from depthnet.runtime.cpu import detect  # noqa: E402

H, W = 480, 640


def scene(n: int, frames: int, seed: int = 0) -> list[list[Detection]]:
    """Per frame, the boxes of ``n`` walking people (module docstring)."""
    rng = np.random.default_rng(seed)
    h = rng.uniform(60, 200, n)
    w = 0.4 * h
    x = rng.uniform(0, W - w)
    y = rng.uniform(0, H - h)
    v = rng.uniform(1, 6, n)[:, None] * _unit(rng.uniform(0, 2 * np.pi, n))
    score = rng.uniform(0.3, 0.95, n)
    out = []
    for _ in range(frames):
        x, y = x + v[:, 0], y + v[:, 1]
        bounce_x, bounce_y = (x < 0) | (x > W - w), (y < 0) | (y > H - h)
        v[bounce_x, 0] *= -1
        v[bounce_y, 1] *= -1
        x, y = np.clip(x, 0, W - w), np.clip(y, 0, H - h)
        dets = []
        for i in range(n):
            if rng.random() < 0.05:  # a missed box
                continue
            j = rng.normal(0, 2, 4)
            box = (x[i] + j[0], y[i] + j[1], x[i] + w[i] + j[2], y[i] + h[i] + j[3])
            dets.append(Detection(tuple(float(c) for c in box), "person", float(score[i])))
        out.append(dets)
    return out


def _unit(angle: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=1)


def measure(n: int, frames: int, runs: int, image: np.ndarray | None) -> dict:
    means, every = [], []
    for r in range(runs):
        boxes = scene(n, frames, seed=r)
        tracker = trk.ByteTracker()
        times = []
        for dets in boxes:
            t0 = time.perf_counter()
            tracker.update(dets, image=image)
            times.append(1000.0 * (time.perf_counter() - t0))
        means.append(statistics.fmean(times))
        every += times
    return {
        "boxes": n,
        "appearance": image is not None,
        "ms_per_frame": round(statistics.median(means), 4),
        "ms_p99": round(float(np.percentile(every, 99)), 4),
        "runs": runs,
        "frames": frames,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--boxes", type=count(1), nargs="+", default=[1, 5, 20])
    p.add_argument("--frames", type=count(1), default=300)
    p.add_argument("--runs", type=count(1), default=5)
    p.add_argument("--json", help="also write the rows as JSON here")
    args = p.parse_args(argv)
    solver = "scipy linear_sum_assignment" if trk._scipy_lsa is not None else "depthnet.follow.tracker.assign"
    load = os.getloadavg()
    print(
        f"CPU: {cpu_name()}, {os.cpu_count()} logical CPUs; load average {load[0]:.2f} {load[1]:.2f} "
        f"{load[2]:.2f}; solver: {solver}"
    )
    print(f"cpu: {detect().describe()}")
    frame = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    rows = []
    print(f"{'boxes':>5}  {'appearance':>10}  {'ms/frame':>9}  {'p99 ms':>8}")
    for n in args.boxes:
        for image in (None, frame):
            row = measure(n, args.frames, args.runs, image)
            rows.append(row)
            print(
                f"{n:>5}  {'yes' if image is not None else 'no':>10}  {row['ms_per_frame']:>9.3f}  {row['ms_p99']:>8.3f}"
            )
    if args.json:
        doc = {**host_record(load), "solver": solver, "rows": rows}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
