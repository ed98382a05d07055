"""Figures of a closed-loop run, like the flight figures of [Part 2 Figs. 7-10]:

- ``trajectory``: top-down view of the room, the drone's path with its heading, the pedestrian's
  path and the position commands p_c;
- ``distance``: true, estimated and desired distance against time (SEARCH shaded);
- ``bearing``: the bearing psi_r (true and measured) and the yaw psi_d with its command psi_c;
- ``modes``: the mode timeline with the detect / not-detect counters.

Each is written as PNG and PDF. matplotlib is imported when `write_figures` runs (the [plots]
extra); without it `write_figures` returns an empty dict.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthnet.follow.controller import SEARCH, TRACK

FIGURES = ("trajectory", "distance", "bearing", "modes")


def _col(trace: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if r[key] is None else float(r[key]) for r in trace])


def _search_spans(ax, t: np.ndarray, modes: list[str]) -> None:
    """Shade the SEARCH intervals of a time axis."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    start = None
    for ti, m in zip(list(t) + [t[-1] + dt], modes + [TRACK]):
        if m == SEARCH and start is None:
            start = ti
        elif m != SEARCH and start is not None:
            ax.axvspan(start, ti, color="0.85", lw=0, zorder=0)
            start = None


def _trajectory(plt, trace, room: dict[str, Any]):
    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    lx, ly = room["size"][0], room["size"][1]
    ax.add_patch(plt.Rectangle((0, 0), lx, ly, fill=False, lw=1.5, color="k"))
    for b in room.get("furniture", []):
        (x0, x1), (y0, y1) = sorted(b["x"]), sorted(b["y"])
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.75"))
    x, y, yaw = _col(trace, "x"), _col(trace, "y"), np.radians(_col(trace, "yaw_deg"))
    px, py = _col(trace, "ped_x"), _col(trace, "ped_y")
    ax.plot(px, py, "-", color="tab:red", lw=2, label="pedestrian")
    ax.plot(px[-1], py[-1], "o", color="tab:red", ms=8)
    ax.plot(x, y, "-", color="tab:blue", lw=1.5, label="drone")
    every = max(1, len(trace) // 25)
    ax.quiver(
        x[::every], y[::every], np.cos(yaw[::every]), np.sin(yaw[::every]),
        color="tab:blue", scale=18, width=0.004, label="drone heading",
    )  # fmt: skip
    track = np.array([r["mode"] == TRACK for r in trace])
    xc, yc = _col(trace, "x_c"), _col(trace, "y_c")
    ax.plot(xc[track], yc[track], "x", color="tab:green", ms=3, alpha=0.6, label="command p_c (TRACK)")
    ax.plot(x[0], y[0], "s", color="tab:blue", ms=7, label="drone start")
    ax.set_xlim(-0.2, lx + 0.2)
    ax.set_ylim(-0.2, ly + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Top-down trajectory")
    ax.legend(loc="upper left", fontsize=8)
    return fig


def _distance(plt, trace, summary):
    fig, ax = plt.subplots(figsize=(8.0, 3.6))
    t = _col(trace, "t")
    _search_spans(ax, t, [r["mode"] for r in trace])
    ref, band = summary["reference_m"], summary["band_m"]
    ax.axhspan(ref - band, ref + band, color="tab:green", alpha=0.12, lw=0)
    ax.axhline(ref, color="tab:green", ls="--", label=f"desired ({ref:.2f} m)")
    ax.plot(t, _col(trace, "true_distance_m"), color="k", label="true")
    ax.plot(t, _col(trace, "estimate_m"), ".", color="tab:orange", ms=3, label="estimated")
    if summary.get("settling_time_s") is not None:
        ax.axvline(summary["settling_time_s"], color="tab:green", lw=0.8, ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance D_XY (m)")
    ax.set_title("Distance to the pedestrian (SEARCH shaded)")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def _bearing(plt, trace):
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    t = _col(trace, "t")
    modes = [r["mode"] for r in trace]
    for ax in (a1, a2):
        _search_spans(ax, t, modes)
    a1.plot(t, _col(trace, "true_bearing_deg"), color="k", label="true psi_r")
    a1.plot(t, _col(trace, "psi_r_deg"), ".", color="tab:orange", ms=3, label="measured psi_r")
    a1.axhline(0.0, color="0.5", lw=0.8)
    a1.set_ylabel("bearing (deg)")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(t, np.unwrap(np.radians(_col(trace, "yaw_deg"))) * 180 / np.pi, label="yaw psi_d")
    a2.plot(t, np.unwrap(np.radians(_col(trace, "psi_c_deg"))) * 180 / np.pi, "--", label="command psi_c")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("yaw (deg)")
    a2.legend(loc="lower right", fontsize=8)
    a1.set_title("Bearing and yaw (SEARCH shaded)")
    return fig


def _modes(plt, trace):
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.0, 3.8), sharex=True, height_ratios=[1, 2])
    t = _col(trace, "t")
    a1.step(t, [1 if r["mode"] == TRACK else 0 for r in trace], where="post", color="k")
    a1.set_yticks([0, 1], [SEARCH, TRACK])
    a1.set_ylim(-0.3, 1.3)
    a1.set_title("Mode timeline")
    misses = _col(trace, "not_detect_count")
    top = max(15.0, 1.5 * float(np.nanmax(misses)))  # the detect counter grows while tracking: clipped
    a2.step(t, np.minimum(_col(trace, "detect_count"), top), where="post", label="detect counter (clipped)")
    a2.step(t, misses, where="post", label="not-detect counter")
    a2.set_ylim(-1.0, top * 1.05)
    missed = np.array([r["dropped"] or r["hidden"] for r in trace])
    if missed.any():
        a2.plot(t[missed], np.zeros(missed.sum()), "|", color="tab:red", ms=8, label="box dropped / hidden")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("count")
    a2.legend(loc="upper right", fontsize=8)
    return fig


def write_figures(
    trace: Sequence[dict[str, Any]], summary: dict[str, Any], room: dict[str, Any], out_dir: str | Path
) -> dict[str, list[str]]:
    """Write the figures into ``out_dir``; returns {name: [png path, pdf path]} ({} without
    matplotlib). ``room``: ``{"size": (x, y, height), "furniture": [...]}`` for the top-down view."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return {}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    makers = {
        "trajectory": lambda: _trajectory(plt, trace, room),
        "distance": lambda: _distance(plt, trace, summary),
        "bearing": lambda: _bearing(plt, trace),
        "modes": lambda: _modes(plt, trace),
    }
    paths: dict[str, list[str]] = {}
    for name in FIGURES:
        fig = makers[name]()
        fig.tight_layout()
        paths[name] = []
        for ext in ("png", "pdf"):
            path = out_dir / f"{name}.{ext}"
            fig.savefig(path, dpi=120)
            paths[name].append(str(path))
        plt.close(fig)
    return paths
