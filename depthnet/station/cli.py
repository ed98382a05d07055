"""Ground-station runner: depth + box distances from an exported ONNX model on a frame stream.

    depthnet ground-station --model model.onnx --source SRC [--boxes boxes.jsonl]
        [--calibration calib.yaml] [--pitch DEG] [--mount-offset DEG] [--focal PX]
        [--readout {17pt,d_min,d_avg,d_median}] [--camera-height M] [--out out.jsonl]
        [--video out.mp4] [--max-frames N] [--log FILE]
        [--tracker on|off] [--target nearest|largest|center|id=N]
        [--view HOST:PORT] [--record FILE.mcap]
    depthnet ground-station --model RUN/checkpoints/best.pt --source SRC ...

``--model`` may also be a depthnet checkpoint, run by PyTorch through the same inference path.
``--backend auto --precision auto`` (the defaults) choose from the CPU's features
(`depthnet.runtime.auto`: bf16 only where it is native); the choice is logged at start-up and
written in the summary.
An ONNX model runs without PyTorch.

SRC: a video file, an image folder, a camera index (0), a stream URL, or ``synthetic``
(procedural rooms with their boxes: runs with nothing downloaded). A camera or a live stream is
read by a thread that keeps only the newest frame (``--realtime`` plays files that way too);
``--boxes -`` / ``--boxes udp://HOST:PORT`` stream the detections, ``--detector`` runs YOLO in
the loop, ``--control`` / ``--commands udp://HOST:PORT`` the tracking controller, the tracker
(on by default: every box of a confirmed track has a ``track_id``), ``--view`` the operator's live
view in Foxglove, ``--record`` the flight record (MCAP; ``depthnet replay``) (docs/tracking.md). Schemas of the boxes file
and of the output lines: depthnet/station/boxes.py, depthnet/station/runner.py and
docs/deployment.md. Exit status:

* 0: the source ended (or --max-frames, or Ctrl-C), even with skipped frames;
* 1: the run went, but an output is incomplete: depth-video frames were lost (their count is
  in the summary), or writing --out / --summary failed (the message names the file);
* 2: a bad model, source, boxes file, calibration, option or output path, a view port in use,
  found before the first frame (outputs are checked writable, and nothing is written, before
  the model loads).

The console lines (stderr) also go to ``<--out stem>.log`` next to ``--out``, or to ``--log FILE``
(`depthnet.logs`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import signal
import sys
import threading
from pathlib import Path

from depthnet.calibration import LinearCorrection
from depthnet.distance import BOX_METHODS
from depthnet.errors import (
    ModelInputError,
    OutputPathError,
    OutputWriteError,
    ProviderUnavailableError,
    error_line,
)
from depthnet.files import check_output_path
from depthnet.follow.config import ControlConfigError
from depthnet.follow.correction import resolve_correction
from depthnet.logs import LogWriter, logging_to
from depthnet.precision import names
from depthnet.runtime.loader import CHOICES, open_model
from depthnet.station.boxes import DEFAULT_FPS, BoxesFileError
from depthnet.station.observe import close_observers, open_recorder, open_view, run_settings
from depthnet.station.options import (
    add_live_arguments,
    build_tracking,
    check_control_flags,
    close_live,
    open_boxes,
)
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import SourceError, open_source
from depthnet.station.video import probe_video_writer
from depthnet.view.server import ViewError, parse_view

log = logging.getLogger(__name__)

PROG = "depthnet ground-station"


def parse_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW, e.g. 480x640, got {text!r}") from None
    if h < 32 or w < 32:
        raise argparse.ArgumentTypeError(f"height and width must be >= 32, got {text!r}")
    return h, w


def _angle(text: str) -> float:
    """An angle in degrees in [-90, 90] (a camera pitch)."""
    value = finite(text)
    if not -90 <= value <= 90:
        raise argparse.ArgumentTypeError(f"must be in [-90, 90] degrees, got {text}")
    return value


def _number_type(minimum: float, strict: bool, integer: bool = False):
    """argparse type: a finite number > minimum (strict) or >= minimum, else a clear usage error."""

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if integer else 'a number'}, got {text!r}"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text}")
        if value <= minimum if strict else value < minimum:
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {minimum:g}, got {text}")
        return value

    return parse


finite = _number_type(-math.inf, strict=True)
positive = _number_type(0, strict=True)
non_negative = _number_type(0, strict=False)
positive_int = _number_type(0, strict=True, integer=True)
non_negative_int = _number_type(0, strict=False, integer=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument(
        "--model",
        required=True,
        help="ONNX model written by export/onnx_export.py (fp32, fp16 or int8), or a depthnet checkpoint (.pt) run by PyTorch",
    )
    p.add_argument(
        "--precision",
        default="auto",
        choices=["auto", *names("torch_inference")],
        help="PyTorch (checkpoints) or OpenVINO inference precision; auto (default): bf16 where the CPU "
        "runs it natively (AMX-BF16 / AVX512-BF16), a measured int8 variant where one is beside the model, "
        "else fp32 (depthnet info shows the choice); an ONNX Runtime model's precision is fixed at export",
    )
    p.add_argument(
        "--backend",
        default="auto",
        choices=CHOICES,
        help="runtime: auto (default: OpenVINO for an exported model where installed, the fastest measured on "
        "every CPU class, else onnxruntime; torch for a checkpoint), onnxruntime, openvino (.onnx or "
        "OpenVINO IR .xml; compiled at the first frame's size and cached next to the model) or torch "
        "(checkpoints); docs/runtime.md",
    )
    p.add_argument(
        "--source", required=True, help="video file | image folder | camera index | stream URL | synthetic"
    )
    p.add_argument(
        "--boxes",
        help='detections, JSON lines {"frame"|"timestamp", "boxes": [{x1,y1,x2,y2,label,score}]} '
        'or one detection a line {"frame"|"timestamp", x1, y1, x2, y2, label, score}: a file, '
        "'-' (standard input) or udp://HOST:PORT (both read while the runner runs)",
    )
    p.add_argument(
        "--box-tolerance",
        type=non_negative,
        default=None,
        help="seconds for matching 'timestamp' lines (default: half a frame period)",
    )
    p.add_argument(
        "--calibration",
        help="calibration YAML (c_o, c_s): corrects the read-out distances, D_c = c_o + c_s * D; "
        "ignored if the model carries the same correction, refused if it carries another",
    )
    p.add_argument(
        "--pitch",
        type=_angle,
        default=None,
        help="camera pitch in degrees below the horizon, positive = looking down "
        "(default 0; synthetic: the rendered camera's)",
    )
    p.add_argument(
        "--mount-offset",
        type=_angle,
        default=0.0,
        help="camera mounting offset angle in degrees, added to the pitch",
    )
    p.add_argument(
        "--focal",
        type=positive,
        default=None,
        help="focal length in px for the bearing (default: the paper's 700.819 px scaled to the frame width)",
    )
    p.add_argument(
        "--readout",
        default="17pt",
        choices=BOX_METHODS,
        help="box distance read-out: the paper's 17-point pattern (default) or d_min / d_avg / d_median "
        "over the box's valid pixels",
    )
    p.add_argument(
        "--camera-height",
        type=positive,
        default=None,
        help="metres above the ground: per-frame ground-plane scale recovery (Pan et al., MoNA Bench, Drones 2024)",
    )
    p.add_argument("--out", help="write the per-frame JSON lines here (default: standard output)")
    p.add_argument("--summary", help="also write the end-of-run summary as JSON here")
    p.add_argument("--log", help="write the console lines here too (default: <--out stem>.log next to --out)")
    p.add_argument(
        "--video",
        help="write a [frame | colourised depth] video with boxes and distances (.avi: MJPG; else H.264 "
        "where OpenCV can write it, otherwise mp4v in <stem>.mp4v.mp4)",
    )
    p.add_argument(
        "--depth-range",
        type=positive,
        default=None,
        help="colour range of the video in metres (default: the model's max depth)",
    )
    p.add_argument(
        "--max-frames",
        type=non_negative_int,
        default=None,
        help="stop after N received frames (synthetic default: 30)",
    )
    p.add_argument(
        "--fps", type=positive, default=None, help="nominal source frame rate (default: the video's, else 30)"
    )
    p.add_argument(
        "--synthetic-size",
        type=parse_size,
        default=(480, 640),
        help="HxW of synthetic frames (default 480x640)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic sequence")
    p.add_argument(
        "--provider",
        default="cpu",
        choices=["cpu", "cuda", "tensorrt"],
        help="ONNX Runtime execution provider (checkpoints: the torch device, cpu or cuda)",
    )
    p.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="intra-op threads of ONNX Runtime or PyTorch (default: physical cores)",
    )
    p.add_argument(
        "--log-every",
        type=non_negative_int,
        default=10,
        help="console FPS line every N processed frames (0: off)",
    )
    p.add_argument(
        "--pipeline",
        choices=["on", "off", "auto"],
        default="auto",
        help="overlap reading, inference and output (and the detector beside the depth) in threads; "
        "auto (default): on for cameras, live streams and --realtime, off for files and folders",
    )
    add_live_arguments(p, positive, non_negative)
    return p


def check_outputs(args: argparse.Namespace) -> None:
    """--out, --summary, --video and --record: writable (and the video container openable), the
    --view address well formed, before any work.

    Nothing is written or truncated here (`check_output_path`); OutputPathError otherwise."""
    given = [
        (option, path)
        for option, path in (
            ("--out", args.out),
            ("--summary", args.summary),
            ("--video", args.video),
            ("--record", args.record),
        )
        if path
    ]
    if args.record and not str(args.record).endswith(".mcap"):
        raise OutputPathError(f"--record: a record is an .mcap file, got {args.record!r}")
    if args.view:
        try:
            parse_view(args.view, "--view")
        except ViewError as e:
            raise OutputPathError(str(e)) from None
    for option, path in given:
        check_output_path(path, option)
    resolved = [Path(path).resolve() for _, path in given]
    if len(set(resolved)) < len(resolved):
        raise OutputPathError(
            f"{' and '.join(o for o, _ in given)} name the same file: give each its own path"
        )
    if args.video:
        probe_video_writer(args.video, args.fps or DEFAULT_FPS)


def _open_out(path: str | None):
    if not path:
        return sys.stdout
    try:
        return open(path, "w")
    except OSError as e:
        raise OutputPathError(f"--out {path}: cannot open for writing ({e.strerror or e})") from e


def _close_out(out, path: str | None) -> None:
    if not path:
        return
    try:
        out.close()
    except OSError as e:  # the last buffered lines did not reach the file
        raise OutputWriteError(f"--out {path}: closing the file failed ({e.strerror or e})") from e


def _write_summary(summary, path: str) -> bool:
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(summary.to_dict(), indent=2))
    except OSError as e:
        print(error_line(PROG, f"--summary {path}: writing failed ({e.strerror or e})"), file=sys.stderr)
        return False
    return True


def _close_observers(observers: list, summary, error: BaseException | None) -> None:
    """Finish the record with the run's summary (or what stopped it) and stop the view."""
    if not observers:
        return
    doc = summary.to_dict() if summary is not None else {}
    if error is not None:
        doc = {**doc, "failed": f"{type(error).__name__}: {error}"}
    close_observers(observers, doc)


def _terminated(signum, frame) -> None:
    """SIGTERM ends the run as Ctrl-C does: the loop stops, the drone's on-exit action runs."""
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:  # the controller and safety flags: the one validation (depthnet.follow.config), naming the flag
        check_control_flags(args)
    except ControlConfigError as e:
        parser.error(str(e))
    if args.depth_rate == "newest" and args.pipeline == "off":  # before any work: RunnerOptions' rule
        parser.error("--depth-rate newest runs the depth network in its own thread: not with --pipeline off")
    try:  # the outputs (and the log beside them) are checked before anything is written
        check_outputs(args)
        log_file = args.log or (Path(args.out).with_suffix(".log") if args.out else None)
        if log_file is not None:
            check_output_path(log_file, "--log")
    except OutputPathError as e:
        print(error_line(PROG, e), file=sys.stderr)
        return 2
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminated) if main_thread else None
    existed = log_file is not None and Path(log_file).exists()
    try:
        with logging_to(log_file, stream=sys.stderr):  # stdout may carry the JSON lines
            rc = _run(args)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    if rc == 2 and log_file is not None and not existed:  # refused before the first frame: no file left
        Path(log_file).unlink(missing_ok=True)
    return rc


def _run(args: argparse.Namespace) -> int:
    observers: list = []
    summary = None
    try:
        view = open_view(args.view)  # a port in use: an error before the model loads
        if view is not None:
            observers.append(view)
            log.info(f"[ground-station] live view on {view.view.address} (Foxglove: docs/tracking.md)")
        model = open_model(
            args.model,
            device=args.provider,
            where="--precision",
            threads=args.threads,
            precision=args.precision,
            backend=args.backend,
            size=None,  # OpenVINO: compiled for the stream's own frame size
        )
        correction = LinearCorrection.from_yaml(args.calibration) if args.calibration else None
        source = open_source(
            args.source,
            fps=args.fps,
            max_frames=args.max_frames,
            synthetic_size=args.synthetic_size,
            seed=args.seed,
            realtime=args.realtime,
        )
        tracking = build_tracking(args)  # before the boxes: a stream binds its socket last
        boxes = None
        try:
            if args.record:
                applied, _ = resolve_correction(model, correction, args.calibration)
                recorder = open_recorder(args.record, run_settings(args, tracking, applied, source, model))
                observers.append(recorder)
                log.info(f"[ground-station] recording to {args.record}")
            if tracking is not None:
                tracking.observers.extend(observers)
            if args.boxes:
                tol = args.box_tolerance if args.box_tolerance is not None else 0.5 / source.fps
                boxes = open_boxes(args.boxes, tolerance=tol, wait_s=args.box_wait)
        except BaseException:
            close_live(boxes, tracking)  # a drone already flying runs its on-exit action
            raise
        options = RunnerOptions(
            pitch_down_deg=args.pitch,
            mount_offset_deg=args.mount_offset,
            focal_px=args.focal,
            camera_height=args.camera_height,
            correction=correction,
            correction_source=args.calibration,
            readout=args.readout,
            depth_range=args.depth_range,
            max_frames=args.max_frames,
            log_every=args.log_every,
            pipeline={"on": True, "off": False}.get(args.pipeline),
            depth_rate=None if args.depth_rate == "auto" else args.depth_rate,
        )
        if model.choice is not None:
            log.info(f"[ground-station] {model.choice.line()}")
        log.info(
            f"[ground-station] {model.meta.model_name} {model.meta.precision} ({model.meta.input_dtype} {model.meta.input_layout} input) "
            f"on {', '.join(model.providers)}; source {source.name}"
        )
        out = _open_out(args.out)
        try:
            summary = run(
                model,
                source,
                boxes=boxes,
                options=options,
                out=out,
                video=args.video,
                tracking=tracking,
                log=LogWriter(log),
            )
        except BaseException:
            close_live(boxes, tracking)
            if args.out:  # closing never replaces the error that stopped the run
                with contextlib.suppress(OSError):
                    out.close()
            raise
        close_live(boxes, tracking)
        _close_out(out, args.out)
    except OutputWriteError as e:  # the run went, an output did not reach its file
        print(error_line(PROG, e), file=sys.stderr)
        _close_observers(observers, summary, e)
        return 1
    except (
        FileNotFoundError,
        ModelInputError,
        ProviderUnavailableError,
        SourceError,
        BoxesFileError,
        ValueError,
        OSError,
    ) as e:
        log.error("%s", error_line(PROG, e))
        _close_observers(observers, summary, e)
        recorder = next((o.recorder for o in observers if hasattr(o, "recorder")), None)
        if recorder is not None and recorder.steps == 0:  # refused before the first frame: no file left
            Path(recorder.path).unlink(missing_ok=True)
        return 2
    except BaseException as e:  # Ctrl-C outside the loop, an unexpected error: the record is finished
        _close_observers(observers, summary, e)
        raise
    _close_observers(observers, summary, None)
    log.info("%s", summary.text())
    complete = _write_summary(summary, args.summary) if args.summary else True
    # lost depth-video frames are in the summary's "video" line; the exit status says so too
    return 0 if complete and not summary.video_errors else 1
