"""The summary of one closed-loop run (`summarize`), from its trace records.

Keys (distances in metres, times in seconds of simulated time from the start of the run; None
where a quantity is undefined, e.g. no settling):

- ``time_to_acquire_s``: the first SEARCH -> TRACK switch;
- ``settling_time_s``: the first time from which on the true distance stays within ``band_m``
  (0.1 m) of the reference, the controller tracking, for ``hold_s`` (2 s) at least (the
  textbook "stays within the band to the end" is ill-posed under persistent gusts, where a
  late excursion would move it to the end of the run; later excursions count in the steady
  errors below, and ``settled_to_end`` says whether there were none);
- ``steady_state_error_m``: mean |true distance - reference| over the steady window;
- ``steady_state_rms_m``: RMS of (true distance - reference) over the steady window;
- ``oscillation_m``: half the spread (5th to 95th percentile) of the true distance over the
  steady window, the amplitude of an oscillation around its mean;
- ``estimate_error_m``: mean |estimated - true distance| over the TRACK steps that have both
  (the estimate of the chosen box, the truth of the pedestrian's box: the paper's comparison
  with its ZED camera, the true depth standing in for the ZED);
- ``mode_switches``: every SEARCH <-> TRACK switch; ``lost_episodes``: TRACK -> SEARCH switches;
- ``identity_switches``, ``wrong_target_s``, ``target_reacquired``: whom the drone followed
  (`depthnet.sim.people.identity_summary`).

The steady window runs from the settling time to the end when the run settles, else over the
second half of the time after acquisition (``steady_window`` says which, ``steady_from_s``
where it starts). More keys: the reference (``reference_m``: the distance the controller
settles at, `settle_distance`), ``mean_distance_m`` and ``drift_m_per_s`` (least-squares
slope) of the true distance over the window, ``max_abs_error_m`` there, ``bearing_abs_mean_deg``
(mean |true bearing| there: psi_r -> 0), ``tracking_fraction``, dropped / hidden detections and
the mean wall-clock latencies of the stages.

Safety (`depthnet.follow.safety`): ``min_distance_m``, the closest horizontal centre-to-centre
distance between the drone and the pedestrian's axis over the run; ``min_obstacle_distance_m``,
the closest horizontal distance from the drone's centre to a furniture block (None in a room
without any); ``landed``; `depthnet.sim.cli.simulate` adds the supervisor's ``interventions``
(reason -> count), the adapter's ``setpoints_sent`` and ``max_speed_m_s`` (the fastest the drone
moved over the ground).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from depthnet.follow.controller import SEARCH, TRACK, ControllerConfig
from depthnet.sim.people import identity_summary

SUMMARY_KEYS = (
    "time_to_acquire_s",
    "settling_time_s",
    "steady_state_error_m",
    "steady_state_rms_m",
    "oscillation_m",
    "estimate_error_m",
    "mode_switches",
    "lost_episodes",
)


def settle_distance(cfg: ControllerConfig) -> float:
    """Where the P-law settles: |o_desired| / K_p (`depthnet.follow.controller`): D_desired for the
    standoff and bearing offsets, sqrt(2) D_desired for the paper's printed offset."""
    if cfg.offset in ("standoff", "bearing"):
        norm = float(cfg.d_desired)
    elif cfg.offset == "paper":
        norm = math.sqrt(2.0) * float(cfg.d_desired)
    else:
        norm = math.hypot(*cfg.offset)
    return norm / float(cfg.k_p)


def _f(v: float | None, digits: int = 4) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), digits)


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _min(values: Sequence[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(min(vals)) if vals else None


def settling_time(t: np.ndarray, inside: np.ndarray, hold_s: float) -> tuple[float | None, bool]:
    """(the first time of a run of ``inside`` samples lasting ``hold_s``, or None; whether the
    samples stay inside from there to the end)."""
    start = None
    for i, ok in enumerate(inside):
        if not ok:
            start = None
            continue
        if start is None:
            start = i
        if t[i] - t[start] >= hold_s - 1e-9:
            return float(t[start]), bool(inside[start:].all())
    return None, False


def summarize(
    trace: Sequence[dict[str, Any]], reference_m: float, *, band_m: float = 0.1, hold_s: float = 2.0
) -> dict[str, Any]:
    """The summary of a run (module docstring) against the reference distance ``reference_m``."""
    if not trace:
        raise ValueError("empty trace: nothing to summarise")
    t = np.array([r["t"] for r in trace], dtype=np.float64)
    end = float(t[-1] + trace[-1]["dt"])
    true = np.array([np.nan if r["true_distance_m"] is None else r["true_distance_m"] for r in trace])
    tracking = np.array([r["mode"] == TRACK for r in trace])
    switches = [r for r in trace if r["switched"]]
    acquire = next((r["t"] for r in switches if r["mode"] == TRACK), None)
    lost = sum(1 for r in switches if r["mode"] == SEARCH)

    inside = tracking & np.isfinite(true) & (np.abs(true - reference_m) <= band_m)
    settling, settled_to_end = settling_time(t, inside, hold_s)

    if settling is not None:
        window, start = "settled", settling
    elif acquire is not None:
        window, start = "second_half_after_acquisition", acquire + (end - acquire) / 2.0
    else:
        window, start = "none", None
    steady: dict[str, Any] = {}
    if start is not None:
        sel = (t >= start) & np.isfinite(true)
        e, ts = true[sel] - reference_m, t[sel]
        if e.size:
            bearing = [abs(r["true_bearing_deg"]) for r, s in zip(trace, sel) if s]
            lo, hi = np.percentile(true[sel], [5, 95])
            steady = {
                "steady_state_error_m": float(np.mean(np.abs(e))),
                "steady_state_rms_m": float(np.sqrt(np.mean(e**2))),
                "oscillation_m": float((hi - lo) / 2.0),
                "mean_distance_m": float(np.mean(true[sel])),
                "max_abs_error_m": float(np.max(np.abs(e))),
                "drift_m_per_s": float(np.polyfit(ts, true[sel], 1)[0]) if e.size > 2 else None,
                "bearing_abs_mean_deg": float(np.mean(bearing)),
            }

    est_err = [
        abs(r["estimate_m"] - r["true_distance_m"])
        for r in trace
        if r["mode"] == TRACK and r["estimate_m"] is not None and r["true_distance_m"] is not None
    ]
    summary: dict[str, Any] = {
        "time_to_acquire_s": _f(acquire),
        "settling_time_s": _f(settling),
        "steady_state_error_m": _f(steady.get("steady_state_error_m")),
        "steady_state_rms_m": _f(steady.get("steady_state_rms_m")),
        "oscillation_m": _f(steady.get("oscillation_m")),
        "estimate_error_m": _f(_mean(est_err)),
        "mode_switches": len(switches),
        "lost_episodes": lost,
        "reference_m": _f(reference_m),
        "band_m": band_m,
        "hold_s": hold_s,
        "settled_to_end": settled_to_end,
        "steady_window": window,
        "steady_from_s": _f(start),
        "mean_distance_m": _f(steady.get("mean_distance_m")),
        "max_abs_error_m": _f(steady.get("max_abs_error_m")),
        "drift_m_per_s": _f(steady.get("drift_m_per_s"), 6),
        "bearing_abs_mean_deg": _f(steady.get("bearing_abs_mean_deg"), 3),
        "final_distance_m": _f(true[-1]) if np.isfinite(true[-1]) else None,
        "final_mode": trace[-1]["mode"],
        "tracking_fraction": _f(float(tracking.mean())),
        "duration_s": _f(end),
        "steps": len(trace),
        "detections_dropped": sum(1 for r in trace if r["dropped"]),
        "steps_hidden": sum(1 for r in trace if r["hidden"]),
        "detect_ms_mean": _f(_mean([r["detect_ms"] for r in trace]), 3),
        "depth_ms_mean": _f(_mean([r["depth_ms"] for r in trace]), 3),
        "control_ms_mean": _f(_mean([r["control_ms"] for r in trace]), 3),
        "latency_ms_mean": _f(_mean([r["latency_ms"] for r in trace]), 3),
        "min_distance_m": _f(_min([r.get("axis_distance_m") for r in trace])),
        "min_obstacle_distance_m": _f(_min([r.get("obstacle_distance_m") for r in trace])),
        "landed": bool(trace[-1].get("landed", False)),
        "steps_stalled": sum(1 for r in trace if r.get("stalled")),
    }
    summary.update(identity_summary(trace))  # identity_switches, wrong_target_s, target_reacquired
    return summary
