"""The safety supervisor's barrier solve per setpoint tick: `closest_velocity` (the active set)
beside the exhaustive candidate search it replaced (`_nearest_keeping`), side by side.

    python bench/barriers.py [--barriers 8 32 100 200 400 800] [--cases 20] [--json FILE]

Each case is a velocity of 0.5 m/s against N obstacle barriers: unit normals in random
directions, allowed approach speeds (d - 0.8 m) / 0.2 s for points at 0.81-0.9 m (the points
within reach that `Supervisor._barriers` keeps). Both solvers run the same cases, alternately;
the report gives the median ms per solve of each, their ratio, and whether the answers agree.
Prints the CPU (and its features) and the load average.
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

from depthnet.follow.safety import _nearest_keeping, closest_velocity  # noqa: E402
from depthnet.runtime.cpu import detect  # noqa: E402


def cases(n: int, k: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(k):
        ang = rng.uniform(-np.pi, np.pi, n)
        normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        allowed = (rng.uniform(0.81, 0.9, n) - 0.8) / 0.2
        heading = rng.uniform(-np.pi, np.pi)
        out.append((0.5 * np.array([np.cos(heading), np.sin(heading)]), normals, allowed))
    return out


def ms_per_solve(solve, work) -> float:
    t0 = time.perf_counter()
    for v, n, a in work:
        solve(v, n, a)
    return 1000.0 * (time.perf_counter() - t0) / len(work)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--barriers", type=count(1), nargs="+", default=[8, 32, 100, 200, 400, 800])
    p.add_argument("--cases", type=count(1), default=20)
    p.add_argument("--rounds", type=count(1), default=3)
    p.add_argument("--json", help="also write the rows as JSON here")
    args = p.parse_args(argv)
    load = os.getloadavg()
    print(
        f"CPU: {cpu_name()}, {os.cpu_count()} logical CPUs; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    print(f"cpu: {detect().describe()}")
    print(f"{'barriers':>8}  {'active set ms':>13}  {'exhaustive ms':>13}  {'ratio':>7}  agree")
    rows = []
    for n in args.barriers:
        work = cases(n, args.cases, seed=n)
        agree = all(
            np.allclose(closest_velocity(v, nn, a), _nearest_keeping(v, nn, a), atol=1e-6)
            for v, nn, a in work
        )
        active, exhaustive = [], []
        for _ in range(args.rounds):  # alternately, so both share the machine's load
            active.append(ms_per_solve(closest_velocity, work))
            exhaustive.append(ms_per_solve(_nearest_keeping, work))
        row = {
            "barriers": n,
            "active_set_ms": round(statistics.median(active), 4),
            "exhaustive_ms": round(statistics.median(exhaustive), 4),
            "agree": bool(agree),
        }
        row["ratio"] = round(row["exhaustive_ms"] / max(row["active_set_ms"], 1e-9), 2)
        rows.append(row)
        print(
            f"{n:>8}  {row['active_set_ms']:>13.3f}  {row['exhaustive_ms']:>13.3f}  {row['ratio']:>6.1f}x  "
            f"{'yes' if agree else 'NO'}"
        )
    if args.json:
        doc = {**host_record(load), "rows": rows}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0 if all(r["agree"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
