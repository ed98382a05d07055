"""Ground-station runner: depth from an exported model on a frame stream, box read-outs (torch-free).

The drone streams 640x480 frames at ~30 Hz to a ground-station PC [Part 2 §1]. Per frame the runner computes the depth with ONNX Runtime (`depthnet.runtime.OnnxDepthModel`)
or with PyTorch from a checkpoint (`depthnet.runtime.torch_runtime.TorchDepthModel`, e.g. in
bf16), and for each detected box the distance read out with ``--readout`` (default the
paper's 17-point pattern, §2.3-2.4; d_min / d_avg / d_median of Machkour et al., Monocular
Based Navigation System for Autonomous Ground Robots Using Multiple Deep Learning Models,
IJCIS 2023) on the raw depth map, then corrected as the paper's eq. 3 corrects a read-out
distance, D_c = c_o + c_s * D (§2.3), the horizontal distance D_xy = D_c cos(pitch + mount offset) and the
bearing atan2(W/2 - x_obj, f); optionally the metric scale from the camera height (Pan et al.,
MoNA Bench, Drones 2024). It writes one JSON line per frame, an optional colourised depth
video, and ends with a `Summary` including the publication rate and the data-utilisation
rate (MoNA Bench §4.3.3). Boxes file: `depthnet.station.boxes`.

Output (JSON lines, one per frame that produced a depth map; skipped frames have no line)::

    {"frame": int, "timestamp": float, "latency_ms": float, ["scale": float|null,]
     "boxes": [{"label", "score", "box": [x1, y1, x2, y2], "distance", "horizontal_distance",
                "bearing" [, "track_id"] [, "raw_distance"] [, "distance_note"] [, "gt_distance"]}]}

distance / horizontal_distance in metres, bearing in degrees (positive = left of the image
centre). distance is null, with a ``distance_note`` saying why, where the box is empty or
outside the frame, holds no valid depth, or its corrected distance is <= 0 (a correction
with c_s < 0 inverts the raw output: never a negative distance). ``raw_distance`` (with a
correction) is the read-out before the correction. ``track_id``: the tracker's id of the box's
confirmed track (`depthnet.station.live.track`). ``gt_distance`` (synthetic source only) is
the same read-out on the rendered ground-truth depth.
latency_ms runs from the frame's capture to its publication; the live loop's fields
(``queue_ms``, ``file``, ``detect_ms``, ``control``) come from `depthnet.station.live`
(docs/tracking.md).

**Depth rate** (``--depth-rate``, docs/tracking.md): ``every`` computes the depth map of every
frame before its line is written; ``newest`` runs boxes, read-outs and controller on every frame
and the depth model in a worker (`depthnet.station.pipeline.NewestWorker`) on the newest frame it
can take, each box read out on the newest depth map in the same image coordinates (lines get
``depth_frame``, ``depth_age_ms``). ``auto``: ``newest`` for newest-frame sources, else ``every``.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from depthnet.camera import PAPER_FOCAL, PAPER_WIDTH, pinhole, scaled_focal
from depthnet.distance import BOX_METHODS, box_distance
from depthnet.errors import ModelInputError, OutputWriteError
from depthnet.follow.correction import NOTE_NO_DEPTH, inverted_correction_warning, resolve_correction
from depthnet.follow.measure import measure_boxes
from depthnet.follow.types import Measurement
from depthnet.scale import recover_scale, scale_consistency
from depthnet.station import live
from depthnet.station.boxes import BoxIndex
from depthnet.station.pipeline import NewestWorker, Overlap, run_newest, run_stages
from depthnet.station.sources import Frame, FrameSource, NewestFrameSource
from depthnet.station.summary import Summary
from depthnet.station.video import VideoSink

FATAL_AFTER_FAILURES = 3  # inference errors on the first frames, with no success: a configuration error
DEPTH_RATES = ("every", "newest")  # --depth-rate (plus auto: None)
NOTE_NO_DEPTH_YET = "no depth map yet"


@dataclass
class RunnerOptions:
    # degrees below the horizon, positive = looking down; None: 0 (synthetic: the frame's)
    pitch_down_deg: float | None = None
    mount_offset_deg: float = 0.0  # camera mounting offset, added to the pitch
    focal_px: float | None = None  # None: paper focal scaled to the frame width (synthetic: the frame's)
    camera_height: float | None = None  # metres: enables ground-plane scale recovery
    correction: Any = None  # LinearCorrection of the read-out distances (--calibration)
    correction_source: str | None = None  # where `correction` comes from (a file), named in warnings
    readout: str = "17pt"  # box read-out, one of depthnet.distance.BOX_METHODS
    depth_range: float | None = None  # colour range of the video, metres (None: model max depth)
    max_frames: int | None = None
    log_every: int = 10
    pipeline: bool | None = None  # read / infer / output in threads (`pipelined`; None: by source)
    depth_rate: str | None = None  # "every" | "newest" (module docstring); None: by source (`depth_rate`)

    def __post_init__(self) -> None:
        if self.readout not in BOX_METHODS:
            raise ValueError(f"readout must be one of {BOX_METHODS}, got {self.readout!r}")
        if self.depth_rate is not None and self.depth_rate not in DEPTH_RATES:
            raise ValueError(f"--depth-rate: must be one of auto, every, newest, got {self.depth_rate!r}")
        if self.depth_rate == "newest" and self.pipeline is False:
            raise ValueError("--depth-rate newest runs the depth in its own thread: not with --pipeline off")


@dataclass
class DepthMap:
    """A depth map of the multi-rate loop and the frame it was computed on."""

    frame: Frame
    depth: np.ndarray  # raw depth, metres, the size of ``frame.image``
    scale: float | None  # ground-plane scale of this map (``camera_height``), rounded


@dataclass
class FrameCamera:
    """The camera of one frame: the options' values, else the source's (synthetic), else defaults."""

    pitch_down_deg: float
    focal: float  # px
    K: np.ndarray | None  # the source's intrinsics; None: a centred pinhole of `focal`


@dataclass
class _Run:
    """The state of one `run`: what every step reads and updates."""

    model: Any
    opts: RunnerOptions
    correction: Any  # applied to every read-out distance; None when there is none
    summary: Summary
    sink: VideoSink | None
    out: IO[str] | None
    log: IO[str]
    start: float
    latencies: list[float] = field(default_factory=list)
    scales: list[float | None] = field(default_factory=list)
    skips: Counter[str] = field(default_factory=Counter)
    failures_in_a_row: int = 0
    inferred: int = 0  # depth maps computed (the output stage may not have written them yet)
    depth_ages_ms: list[float] = field(default_factory=list)  # multi-rate loop: each line's depth age
    no_depth_yet: int = 0  # multi-rate loop: lines written before the first depth map
    loop_s: float | None = None  # seconds the loop ran (start to the source's end)
    stage_ms: dict[str, list[float]] = field(default_factory=dict)  # stage -> per-frame times
    depth_rate: str = "every"  # the loop that runs (`depth_rate`)
    depth_worker: NewestWorker | None = None  # the multi-rate loop's depth worker
    lock: threading.Lock = field(default_factory=threading.Lock)  # the stages' shared counters and log

    def say(self, frame: Frame, text: str) -> None:
        with self.lock:  # one write a line: the stage threads never interleave their lines
            self.log.write(f"[ground-station] frame {frame.index}: {text}\n")

    def skip(self, reason: str) -> None:
        with self.lock:
            self.skips[reason] += 1

    def timed(self, stage: str, t0: float) -> float:
        """Record the time since ``t0`` (perf_counter seconds) as one frame's ``stage`` time; return now."""
        now = time.perf_counter()
        self.stage_ms.setdefault(stage, []).append(1000.0 * (now - t0))
        return now


def _r(v: float | None, digits: int) -> float | None:
    return None if v is None else round(float(v), digits)


def box_record(
    m: Measurement, *, readout: str = "17pt", gt_depth: np.ndarray | None = None, corrected: bool = False
) -> dict[str, Any]:
    """One output box of the JSON lines from its `Measurement` (`depthnet.follow.measure`): the
    read-out distance D_c, D_xy, the bearing in degrees (for the reader; radians inside), the raw
    read-out when a correction is applied (``corrected``), and ``distance_note`` when the distance
    is None. ``gt_distance`` (with `gt_depth`) is the same read-out on the ground truth."""
    det = m.detection
    rec = {
        "label": det.label,
        "score": det.score,
        "box": [float(v) for v in det.box],
        "distance": _r(m.distance, 4),
        "horizontal_distance": _r(m.d_xy, 4),
        "bearing": _r(None if m.bearing is None else math.degrees(m.bearing), 3),
    }
    if det.track_id is not None:
        rec["track_id"] = det.track_id
    if corrected:
        rec["raw_distance"] = _r(m.raw_distance, 4)
    if m.note is not None:
        rec["distance_note"] = m.note
    if gt_depth is not None:
        rec["gt_distance"] = _r(
            box_distance(gt_depth, m.clipped, readout) if m.clipped is not None else None, 4
        )
    return rec


# ----------------------------------------------------------------------------- the steps
def _start(model, source: FrameSource, opts: RunnerOptions, out, video, log) -> _Run:
    correction, correction_desc = resolve_correction(model, opts.correction, opts.correction_source)
    log = log if log is not None else sys.stderr
    origin = (
        str(model.path) if model.meta.correction is not None else (opts.correction_source or "--calibration")
    )
    warning = inverted_correction_warning(correction, origin)
    if warning:
        print(f"[ground-station] {warning}", file=log)
        correction_desc += " (c_s <= 0: see the warning)"
    summary = Summary(
        source=source.name,
        source_fps=source.fps,
        correction=correction_desc,
        model=f"{model.meta.model_name} {model.meta.precision} ({model.path.name})",
        providers=model.providers,
        runtime_choice=choice.line() if (choice := getattr(model, "choice", None)) is not None else "",
        readout=opts.readout,
    )
    depth_range = opts.depth_range or model.meta.max_depth
    sink = VideoSink(video, source.fps, depth_range) if video else None
    return _Run(model, opts, correction, summary, sink, out, log, start=time.perf_counter())


def _read(frames, source: FrameSource, run: _Run) -> tuple[Frame | None, str | None]:
    """The next frame, or (None, why the run stops)."""
    max_frames = run.opts.max_frames
    if max_frames is not None and run.summary.frames_received >= max_frames:
        # checked before reading: a live source is not read once more
        return None, f"max frames ({max_frames})"
    t0 = time.perf_counter()
    frame = next(frames, None)
    if frame is None:
        return None, source.end_reason
    run.timed("read", t0)
    run.summary.frames_received += 1
    return frame, None


def _skip(run: _Run, frame: Frame) -> None:
    run.skip((frame.skip_reason or "unreadable").split(":")[0])
    run.say(frame, f"skipped ({frame.skip_reason})")


def _infer(run: _Run, frame: Frame) -> np.ndarray | None:
    """The raw depth map, or None for a frame whose inference raised or gave no finite depth."""
    try:
        depth = run.model.predict(frame.image)
        if not np.isfinite(depth).any():  # e.g. non-finite weights: a failure, never a frame of nulls
            raise FloatingPointError("the depth map holds no finite value")
    except ModelInputError:
        raise
    except Exception as e:  # one bad frame never stops the runner ...
        run.failures_in_a_row += 1
        run.skip("inference_error")
        run.say(frame, f"inference failed ({type(e).__name__}: {e})")
        if run.inferred == 0 and run.failures_in_a_row >= FATAL_AFTER_FAILURES:
            # ... but a model that never works is a configuration error
            raise ModelInputError(
                f"{run.model.path}: inference failed on the first {run.failures_in_a_row} frames: {e}"
            ) from e
        return None
    run.failures_in_a_row = 0
    run.inferred += 1
    return depth


def frame_camera(frame: Frame, width: int, opts: RunnerOptions) -> FrameCamera:
    cam = frame.camera or {}
    pitch = opts.pitch_down_deg if opts.pitch_down_deg is not None else cam.get("pitch_down_deg", 0.0)
    focal = opts.focal_px or cam.get("focal") or scaled_focal(PAPER_FOCAL, width, PAPER_WIDTH)
    return FrameCamera(pitch, focal, cam.get("K"))


def read_out(
    depth: np.ndarray,
    frame: Frame,
    boxes: BoxIndex | None,
    camera: FrameCamera,
    opts: RunnerOptions,
    correction=None,
    track=None,
) -> tuple[list[Measurement], list[dict[str, Any]]]:
    """The `Measurement` of each detection of the frame (the boxes file's, else the source's own)
    and its `box_record`; ``track``: detections -> detections with track ids (the tracker)."""
    dets = boxes.lookup(frame.index, frame.timestamp) if boxes is not None else (frame.detections or [])
    if track is not None:
        dets = track(dets)
    gt_depth = frame.gt_depth if frame.detections is not None else None
    meas = measure_boxes(
        depth,
        dets,
        focal=camera.focal,
        readout=opts.readout,
        pitch_down_deg=camera.pitch_down_deg,
        mount_offset_deg=opts.mount_offset_deg,
        correction=correction,
    )
    records = [
        box_record(m, readout=opts.readout, gt_depth=gt_depth, corrected=correction is not None) for m in meas
    ]
    return meas, records


def _scale(run: _Run, frame: Frame, depth: np.ndarray, camera: FrameCamera) -> float | None:
    """The ground-plane scale of the frame (rounded) with ``camera_height`` set; None otherwise or when no plane fits."""
    if run.opts.camera_height is None:
        return None
    h, w = depth.shape
    K = camera.K if camera.K is not None else pinhole(camera.focal, camera.focal, w / 2.0, h / 2.0)
    try:
        s = recover_scale(
            depth,
            K,
            run.opts.camera_height,
            pitch_down_deg=camera.pitch_down_deg + run.opts.mount_offset_deg,
            rng=frame.index,
        )
    except Exception as e:  # a failed plane fit is a missing scale, not a lost frame
        run.say(frame, f"scale recovery failed ({e})")
        s = None
    run.scales.append(s)
    return _r(s, 5)


def _write(
    run: _Run, frame: Frame, depth, records: list[dict[str, Any]], scale, latency: float, extra=None
) -> None:
    """The frame's JSON line, its video frame, the summary counters and the console line."""
    run.latencies.append(latency)
    line: dict[str, Any] = {
        "frame": frame.index,
        "timestamp": round(frame.timestamp, 4),
        "latency_ms": round(latency, 2),
    }
    line.update(extra or {})
    if run.opts.camera_height is not None:
        line["scale"] = scale
    line["boxes"] = records
    summary = run.summary
    summary.frames_processed += 1
    summary.boxes += len(records)
    summary.boxes_without_distance += sum(r["distance"] is None for r in records)
    for r in records:
        if "distance_note" in r:
            reason = r["distance_note"].split(":")[0]
            summary.null_distance_reasons[reason] = summary.null_distance_reasons.get(reason, 0) + 1
    if run.out is not None:
        try:
            run.out.write(json.dumps(line) + "\n")
            run.out.flush()
        except OSError as e:
            name = getattr(run.out, "name", "the output")
            raise OutputWriteError(
                f"{name}: writing the JSON line of frame {frame.index} failed ({e.strerror or e}); "
                f"{summary.frames_processed - 1} lines were written"
            ) from e
    if run.sink is not None and not run.sink.write(frame.image, depth, records) and run.sink.frames_lost == 1:
        # the depth video is a by-product: reported once, counted in the summary, never a stop
        run.say(frame, f"depth video {run.sink.path}: {run.sink.error}; frames not written are counted")
    every = run.opts.log_every
    if every and summary.frames_processed % every == 1 % every:
        elapsed = time.perf_counter() - run.start
        run.say(
            frame,
            f"{summary.frames_processed / elapsed:.2f} FPS, latency {latency:.0f} ms, "
            f"{len(records)} boxes, skipped {sum(run.skips.values())}",
        )


def _finish(run: _Run, end_reason: str) -> Summary:
    summary = run.summary
    if run.sink is not None:
        summary.video_errors, summary.video_error = run.sink.frames_lost, run.sink.error
    summary.end_reason = end_reason
    summary.wall_s = time.perf_counter() - run.start
    summary.frames_skipped = summary.frames_received - summary.frames_processed
    summary.skip_reasons = dict(run.skips)
    if run.latencies:
        lat = np.asarray(run.latencies)
        summary.latency_ms_mean = float(lat.mean())
        summary.latency_ms_p50, summary.latency_ms_p90, summary.latency_ms_p99 = (
            float(np.percentile(lat, q)) for q in (50, 90, 99)
        )
        summary.mean_fps = 1000.0 / float(lat.mean())
    if summary.wall_s > 0 and summary.frames_processed:
        summary.publication_rate_hz = summary.frames_processed / summary.wall_s
        summary.realtime_utilisation = min(1.0, summary.publication_rate_hz / summary.source_fps)
    if summary.frames_received:
        summary.data_utilisation = summary.frames_processed / summary.frames_received
    summary.set_stages(run.stage_ms)
    summary.scale_recovery = run.opts.camera_height is not None
    if run.scales:
        valid = [s for s in run.scales if s is not None]
        summary.scale_frames = len(valid)
        summary.scale_mean = float(np.mean(valid)) if valid else None
        summary.scale_cv_percent = scale_consistency(run.scales)
    return summary


# ----------------------------------------------------------------------------- the loop
def depth_rate(source: FrameSource, opts: RunnerOptions) -> str:
    """``opts.depth_rate``, else ``newest`` for newest-frame sources (a camera, a live stream,
    ``--realtime``) unless the pipeline is switched off, ``every`` for in-order ones."""
    if opts.depth_rate is not None:
        return opts.depth_rate
    return "newest" if isinstance(source, NewestFrameSource) and opts.pipeline is not False else "every"


def pipelined(source: FrameSource, opts: RunnerOptions) -> bool:
    """Whether the loop runs overlapped: ``opts.pipeline``, else on for newest-frame sources (a
    stream the model may not keep up with), off for in-order ones (files, folders)."""
    return opts.pipeline if opts.pipeline is not None else isinstance(source, NewestFrameSource)


def _depth(run: _Run, frame: Frame, tracking: live.Tracking | None, overlap: Overlap | None):
    """The inference stage of one frame: the depth map and, with a detector, its boxes (beside
    the depth model with ``overlap``, else after it). Returns (depth, t0) or None (failed)."""
    t0 = time.perf_counter()
    detector = tracking is not None and tracking.detector is not None

    def detect() -> None:
        t = time.perf_counter()
        live.detect(tracking, frame, run.say)
        run.timed("detect", t)

    def infer():
        t = time.perf_counter()
        depth = _infer(run, frame)
        run.timed("infer", t)
        return depth

    if overlap is not None and detector:
        depth = overlap.run(infer, detect)
    else:
        depth = infer()
        if depth is not None and detector:
            detect()
    return None if depth is None else (depth, t0)


def _publish(run: _Run, frame: Frame, depth, t0: float, boxes, tracking: live.Tracking | None) -> None:
    """The output stage of one frame: read-outs, scale, controller, JSON line, video."""
    t = time.perf_counter()
    camera = frame_camera(frame, depth.shape[1], run.opts)
    tracker = (
        None if tracking is None else lambda d: live.track(tracking, frame, d, depth.shape[1], camera.focal)
    )
    meas, records = read_out(depth, frame, boxes, camera, run.opts, run.correction, tracker)
    scale = _scale(run, frame, depth, camera)
    extra = live.line_fields(tracking, frame, meas, t0, depth, camera)
    _write(run, frame, depth, records, scale, live.latency_ms(frame, t0), extra)
    run.timed("output", t)


def _depth_map(run: _Run, frame: Frame) -> DepthMap | None:
    """The multi-rate loop's worker step: the frame's depth map and its scale (None: failed)."""
    t = time.perf_counter()
    depth = _infer(run, frame)
    run.timed("infer", t)
    if depth is None:
        return None
    return DepthMap(frame, depth, _scale(run, frame, depth, frame_camera(frame, depth.shape[1], run.opts)))


def _publish_newest(
    run: _Run, frame: Frame, dmap: DepthMap | None, t0: float, boxes, tracking: live.Tracking | None
) -> None:
    """The multi-rate loop's output for one frame: its boxes read out on the newest depth map
    ``dmap``, the controller, the JSON line. A box maps onto an older depth map in the same
    image coordinates: the map has the size of the frame it was computed on and the box is laid
    on it pixel for pixel, as if the camera had not moved since (the bearing is the current box's,
    the distance as old as the map: ``depth_age_ms``, capture to capture)."""
    t = time.perf_counter()
    if dmap is not None:
        depth, old = dmap.depth, dmap.frame
        both = frame.capture_time is not None and old.capture_time is not None
        age = (frame.capture_time - old.capture_time) if both else (frame.timestamp - old.timestamp)
        run.depth_ages_ms.append(round(max(0.0, 1000.0 * age), 2))
        depth_fields = {"depth_frame": old.index, "depth_age_ms": run.depth_ages_ms[-1]}
    else:  # nothing to read yet: the boxes keep their bearing, their distance says why it is missing
        depth = np.full(frame.image.shape[:2], np.nan, np.float32)
        run.no_depth_yet += 1
        depth_fields = {"depth_frame": None, "depth_age_ms": None}
    camera = frame_camera(frame, depth.shape[1], run.opts)
    tracker = (
        None if tracking is None else lambda d: live.track(tracking, frame, d, depth.shape[1], camera.focal)
    )
    meas, records = read_out(depth, frame, boxes, camera, run.opts, run.correction, tracker)
    if dmap is None:
        meas = [m._replace(note=NOTE_NO_DEPTH_YET) if m.note == NOTE_NO_DEPTH else m for m in meas]
        for r in records:
            if r.get("distance_note") == NOTE_NO_DEPTH:
                r["distance_note"] = NOTE_NO_DEPTH_YET
    extra = {**depth_fields, **live.line_fields(tracking, frame, meas, t0, dmap and dmap.depth, camera)}
    _write(run, frame, depth, records, dmap and dmap.scale, live.latency_ms(frame, t0), extra)
    run.timed("output", t)


def _sequential(run: _Run, frames, source: FrameSource, boxes, tracking) -> str | None:
    while True:
        frame, end_reason = _read(frames, source, run)
        if frame is None:
            return end_reason
        if frame.image is None:
            _skip(run, frame)
            continue
        result = _depth(run, frame, tracking, None)
        if result is not None:
            _publish(run, frame, *result, boxes, tracking)


def _newest(run: _Run, frames, source: FrameSource, boxes, tracking) -> str | None:
    """The multi-rate loop (module docstring): boxes, read-outs and controller on every frame
    here, the depth model in its worker on the newest frame it can take."""

    def detect(frame: Frame) -> None:
        if tracking is not None and tracking.detector is not None:
            t = time.perf_counter()
            live.detect(tracking, frame, run.say)
            run.timed("detect", t)

    run.depth_worker = NewestWorker(lambda frame: _depth_map(run, frame), name="gs-depth")
    return run_newest(
        lambda: _read(frames, source, run),
        run.depth_worker,
        detect,
        lambda frame, dmap, t0: _publish_newest(run, frame, dmap, t0, boxes, tracking),
        lambda frame: _skip(run, frame),
    )


def _overlapped(run: _Run, frames, source: FrameSource, boxes, tracking) -> str | None:
    overlap = Overlap("gs-detect") if tracking is not None and tracking.detector is not None else None
    try:
        return run_stages(
            lambda: _read(frames, source, run),
            lambda frame: _depth(run, frame, tracking, overlap),
            lambda frame, result: _publish(run, frame, *result, boxes, tracking),
            lambda frame: _skip(run, frame),
            read_ahead=not isinstance(source, NewestFrameSource),
        )
    finally:
        if overlap is not None:
            overlap.close()


def run(
    model,
    source: FrameSource,
    *,
    boxes: BoxIndex | None = None,
    options: RunnerOptions | None = None,
    out: IO[str] | None = None,
    video: str | Path | None = None,
    log: IO[str] | None = None,
    tracking: live.Tracking | None = None,
) -> Summary:
    """Process `source` until it ends (or ``max_frames`` frames were received, or Ctrl-C).

    `model` is an `OnnxDepthModel` or a `TorchDepthModel` (anything with ``predict(frame_bgr)``,
    ``meta``, ``path`` and ``providers``). Per frame: read (unreadable/empty frames are skipped
    and counted), infer the raw depth map (frames whose inference raised or gave no finite
    depth are skipped and counted; a model that fails on its first frames with nothing
    processed is a configuration error and raises), read out and correct each box, the
    optional ground-plane scale, then write one JSON line to `out` (a failed write raises
    OutputWriteError naming the file), the video frame and the counters.
    `tracking` (`depthnet.station.live.Tracking`): the detector, controller and
    commands of the live loop, run on each frame around the read-outs.
    With ``options.pipeline`` (default: on for newest-frame sources, `pipelined`) the stages
    run overlapped in threads (`depthnet.station.pipeline`), the detector beside the
    depth model; the lines are the same, in the same order. The summary gives each stage's
    time per frame either way (``stage_ms``). With ``options.depth_rate`` "newest" (default for
    newest-frame sources, `depth_rate`) the boxes, read-outs and controller run on every frame
    and the depth model in its worker on the newest frame (module docstring); the rates of
    both loops go into ``summary.live`` (`depthnet.station.live.rates`).
    """
    state = _start(model, source, options or RunnerOptions(), out, video, log)
    state.depth_rate = depth_rate(source, state.opts)
    if state.depth_rate == "newest":
        state.summary.pipeline, loop = True, _newest  # the depth runs beside the loop
    else:
        state.summary.pipeline = pipelined(source, state.opts)
        loop = _overlapped if state.summary.pipeline else _sequential
    end_reason = None
    frames = iter(source)
    try:
        end_reason = loop(state, frames, source, boxes, tracking)
    except KeyboardInterrupt:
        end_reason = "interrupted"
    finally:
        state.loop_s = time.perf_counter() - state.start
        source.close()
        if state.sink is not None:
            state.sink.close()
    live.finish(tracking, source, boxes, state.summary, state.skips)
    summary = _finish(state, end_reason or source.end_reason)
    # the rates of a live run (a plain depth run has its publication rate)
    if tracking is not None or state.depth_rate == "newest":
        summary.live.update(
            live.rates(
                tracking,
                depth_rate=state.depth_rate,
                loop_s=state.loop_s or 0.0,
                frames=summary.frames_processed,
                depth_maps=state.inferred,
                worker=state.depth_worker,
                ages_ms=state.depth_ages_ms,
                without_depth=state.no_depth_yet,
            )
        )
    return summary
