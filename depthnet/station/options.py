"""Command-line options of the live loop (``export/ground_station.py``): realtime playback,
streamed boxes, the detector in the loop, the tracking controller and its UDP commands.

`add_live_arguments` adds the options to the ground station's parser; `open_boxes`,
`build_tracking` and `close_live` turn them into the objects `depthnet.station.runner.run`
takes. Behaviour and schemas: docs/tracking.md.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.runtime.detector import COCO_NAMES, YoloDetector
from depthnet.runtime.onnx_runtime import PROVIDERS
from depthnet.station.box_stream import BoxStream, is_stream
from depthnet.station.boxes import BoxIndex
from depthnet.station.live import Tracking
from depthnet.udp import UdpCommandSender

__all__ = ["add_live_arguments", "build_tracking", "close_live", "open_boxes", "parse_classes"]


def parse_classes(text: str) -> tuple[int, ...] | None:
    """``--classes``: comma-separated COCO names or class ids (``person,car``, ``0,2``); ``all``: None."""
    if text.strip().lower() == "all":
        return None
    ids = []
    for item in (t.strip() for t in text.split(",")):
        if item.isdigit():
            ids.append(int(item))
        elif item in COCO_NAMES:
            ids.append(COCO_NAMES.index(item))
        else:
            raise argparse.ArgumentTypeError(
                f"unknown class {item!r}: a COCO name (person, car, ...), a class id, or 'all'"
            )
    if not ids:
        raise argparse.ArgumentTypeError("expected at least one class")
    return tuple(ids)


def _unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def add_live_arguments(p: argparse.ArgumentParser, positive, non_negative) -> None:
    """The live-loop options (``positive`` / ``non_negative``: the parser's number types)."""
    g = p.add_argument_group("live loop (docs/tracking.md)")
    g.add_argument(
        "--realtime",
        action="store_true",
        help="play a file, folder or synthetic source at its frame rate in a reader thread that keeps only "
        "the newest frame (dropped frames are counted), as a live camera would be; "
        "camera indices and live stream URLs always work this way",
    )
    g.add_argument(
        "--box-wait",
        type=non_negative,
        default=0.0,
        help="with --boxes - or udp://: wait up to S seconds for a frame's line before publishing it "
        "(default 0: never wait; lines that come after their frame are counted late)",
    )
    g.add_argument(
        "--detector",
        help="ultralytics-format YOLO ONNX model (YOLOv5 / YOLOv8 / YOLO11 / YOLOv3u layouts) run on every "
        "frame; its boxes replace --boxes and the source's",
    )
    g.add_argument(
        "--detector-backend",
        choices=("onnxruntime", "openvino"),
        default="onnxruntime",
        help="runtime of the --detector model: onnxruntime (--provider applies) or openvino (CPU)",
    )
    g.add_argument(
        "--classes",
        type=parse_classes,
        default=(0,),
        help="detector classes kept: COCO names or ids, comma-separated, or 'all' (default: person)",
    )
    g.add_argument(
        "--conf", type=_unit_interval, default=0.25, help="detector score threshold (default 0.25)"
    )
    g.add_argument("--nms-iou", type=_unit_interval, default=0.45, help="detector NMS IoU threshold (0.45)")
    g.add_argument(
        "--control",
        action="store_true",
        help="run the P-type tracking controller on every frame (in the drone's body frame: no odometry "
        "input) and write its command into the JSON line",
    )
    g.add_argument(
        "--commands",
        help="udp://HOST:PORT: send each command as one JSON datagram (implies --control)",
    )
    g.add_argument(
        "--d-desired", type=positive, default=2.0, help="controller stand-off distance in metres (2)"
    )
    g.add_argument("--k-psi", type=positive, default=1.0, help="controller yaw gain K_psi (1)")
    g.add_argument("--k-p", type=positive, default=1.0, help="controller position gain K_p (1)")
    g.add_argument(
        "--track-label",
        action="append",
        default=None,
        help="box label the controller may follow (repeatable; default: every box of the frame)",
    )


def open_boxes(spec: str, *, tolerance: float, wait_s: float = 0.0) -> BoxIndex | BoxStream:
    """``--boxes``: a file (read whole, validated before the first frame), ``-`` or ``udp://HOST:PORT``
    (read while the runner runs)."""
    if is_stream(spec):
        return BoxStream(spec, tolerance=tolerance, wait_s=wait_s)
    boxes = BoxIndex.load(spec, tolerance=tolerance)
    for note in boxes.notes():
        print(f"[ground-station] {note}", file=sys.stderr)
    return boxes


def build_tracking(args: argparse.Namespace) -> Tracking | None:
    """The detector, controller and command sender the options ask for (None: none of them)."""
    control = args.control or args.commands is not None
    if args.track_label and not control:
        raise ValueError("--track-label needs --control or --commands")
    if args.detector is None and not control:
        return None
    if args.detector is not None and args.boxes:
        raise ValueError("--detector and --boxes both give the boxes: pass one of them")
    detector = None
    if args.detector is not None:
        detector = YoloDetector(
            args.detector,
            conf=args.conf,
            iou=args.nms_iou,
            classes=args.classes,
            providers=PROVIDERS[args.provider],
            threads=args.threads,
            backend=args.detector_backend,
        )
    controller = commands = None
    if control:
        config = ControllerConfig(
            k_psi=args.k_psi, k_p=args.k_p, d_desired=args.d_desired, frame="body", offset="bearing"
        )
        controller = TrackingController(config)
        if args.commands is not None:
            try:
                commands = UdpCommandSender(args.commands)
            except (OSError, ValueError) as e:
                raise ValueError(f"--commands {args.commands}: {e}") from e
    labels = frozenset(args.track_label) if args.track_label else None
    return Tracking(detector=detector, controller=controller, commands=commands, track_labels=labels)


def close_live(boxes: Any, tracking: Tracking | None) -> None:
    """Stop the boxes reader and close the command socket (what `open_boxes` / `build_tracking` opened)."""
    if isinstance(boxes, BoxStream):
        boxes.close()
    if tracking is not None and tracking.commands is not None:
        tracking.commands.close()
