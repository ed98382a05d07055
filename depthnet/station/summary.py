"""The ground station's end-of-run summary: counts, rates, latency percentiles, stage times, scale consistency.

The publication rate (depth maps per wall-clock second) and the data-utilisation rate (depth
maps / frames received) are the evaluation numbers of Pan et al. (MoNA Bench, Drones 2024,
§4.3.3); the scale CV is its scale consistency.

``stage_ms``: each stage's time per frame (mean, median, count) - ``read`` (the source's next
frame: the decode of a file, the wait for a live frame), ``infer`` (the depth model's
``predict``: pre-processing and network), ``detect`` (the detector), ``output`` (read-outs,
scale, controller, JSON line and video). ``inference_hz`` = 1000 / mean ``infer``;
``rate_vs_inference`` = publication rate / inference_hz: the sequential loop stays below 1 by
the other stages' share, the pipelined loop (``pipeline``) reaches ~1 on a stream faster than
the model.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from depthnet.station.boxes import DEFAULT_FPS


@dataclass
class Summary:
    source: str
    end_reason: str = ""
    frames_received: int = 0
    frames_processed: int = 0
    frames_skipped: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    mean_fps: float | None = None
    publication_rate_hz: float | None = None
    data_utilisation: float | None = None
    source_fps: float = DEFAULT_FPS
    realtime_utilisation: float | None = None
    latency_ms_mean: float | None = None
    latency_ms_p50: float | None = None
    latency_ms_p90: float | None = None
    latency_ms_p99: float | None = None
    boxes: int = 0
    boxes_without_distance: int = 0
    null_distance_reasons: dict[str, int] = field(default_factory=dict)  # by `distance_note`
    readout: str = "17pt"  # the box read-out method (`depthnet.distance.BOX_METHODS`)
    video_errors: int = 0  # frames lost from the depth video (all of them when its writer never opened)
    video_error: str | None = None  # the first reason
    scale_recovery: bool = False
    scale_frames: int = 0
    scale_mean: float | None = None
    scale_cv_percent: float | None = None
    correction: str = "none"
    model: str = ""
    providers: list[str] = field(default_factory=list)
    runtime_choice: str = ""  # how the backend and precision were chosen (``auto``: the CPU's features)
    live: dict[str, Any] = field(default_factory=dict)  # live loop counters (depthnet.station.live)
    # with --drone (depthnet.station.flight): the supervisor's interventions (reason -> count),
    # whether the drone landed, the setpoints sent and the fastest the drone moved (m/s)
    interventions: dict[str, int] | None = None
    landed: bool | None = None
    setpoints_sent: int | None = None
    max_speed_m_s: float | None = None
    pipeline: bool = False  # the stages ran overlapped (depthnet.station.pipeline)
    stage_ms: dict[str, dict[str, float]] = field(default_factory=dict)  # stage -> mean, p50 (ms), frames
    inference_hz: float | None = None  # 1000 / mean inference time
    rate_vs_inference: float | None = None  # publication rate / inference_hz

    def set_stages(self, times: Mapping[str, Sequence[float]]) -> None:
        """The per-stage statistics from each stage's per-frame times (ms)."""
        self.stage_ms = {
            stage: {
                "mean": round(statistics.fmean(ts), 3),
                "p50": round(statistics.median(ts), 3),
                "frames": len(ts),
            }
            for stage, ts in times.items()
            if ts
        }
        infer = self.stage_ms.get("infer")
        if infer and infer["mean"] > 0:
            self.inference_hz = 1000.0 / infer["mean"]
            if self.publication_rate_hz is not None:
                self.rate_vs_inference = self.publication_rate_hz / self.inference_hz

    def text(self) -> str:
        def f(v, spec):
            return "-" if v is None else format(v, spec)

        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(self.skip_reasons.items())) or "none"
        lines = [
            f"source      {self.source} ({self.end_reason})",
            f"model       {self.model} on {', '.join(self.providers)}; correction {self.correction}",
            *([f"runtime     {self.runtime_choice}"] if self.runtime_choice else []),
            f"frames      {self.frames_received} received, {self.frames_processed} processed, {self.frames_skipped} skipped ({reasons})",
            f"rate        publication {f(self.publication_rate_hz, '.2f')} Hz, mean FPS {f(self.mean_fps, '.2f')} "
            f"(1 / mean latency), wall {self.wall_s:.1f} s",
            f"utilisation data {f(self.data_utilisation and 100 * self.data_utilisation, '.1f')}% (depth maps / frames received), "
            f"real time {f(self.realtime_utilisation and 100 * self.realtime_utilisation, '.1f')}% of a {self.source_fps:g} Hz stream",
            f"latency     p50 {f(self.latency_ms_p50, '.1f')} ms, p90 {f(self.latency_ms_p90, '.1f')} ms, p99 {f(self.latency_ms_p99, '.1f')} ms",
            f"stages      {'pipelined' if self.pipeline else 'sequential'}: "
            + (", ".join(f"{k} {v['mean']:.1f}" for k, v in self.stage_ms.items()) or "-")
            + f" ms a frame (mean); publication = {f(self.rate_vs_inference, '.2f')} x 1 / inference time",
            f"boxes       {self.boxes} ({self.boxes_without_distance} without a valid distance"
            + "".join(f"; {n} {reason}" for reason, n in sorted(self.null_distance_reasons.items()))
            + f"), read-out {self.readout}",
        ]
        if self.video_errors:
            lines.append(
                f"video       {self.video_errors} of {self.frames_processed} frames lost from the depth video "
                f"({self.video_error})"
            )
        if self.scale_recovery:
            lines.append(
                f"scale       mean {f(self.scale_mean, '.4f')} over {self.scale_frames} frames, CV {f(self.scale_cv_percent, '.2f')}%"
            )
        if self.landed is not None:
            acted = ", ".join(f"{k} {v}" for k, v in self.interventions.items()) or "none"
            lines.append(
                f"flight      landed {self.landed}, {self.setpoints_sent} setpoints, fastest "
                f"{self.max_speed_m_s:.2f} m/s; interventions: {acted}"
            )
        if self.live:
            lines.append(
                "live        "
                + ", ".join(f"{k} {v}" for k, v in self.live.items() if k != "box_bad_examples")
            )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
