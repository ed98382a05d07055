"""Command-line options of the live loop (``export/ground_station.py``): realtime playback,
streamed boxes, the detector in the loop, the tracker, the tracking controller and its UDP
commands, the live view and the flight record.

`add_live_arguments` adds the options to the ground station's parser; `open_boxes`,
`build_tracking` and `close_live` turn them into the objects `depthnet.station.runner.run`
takes. Behaviour and schemas: docs/tracking.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import fields
from typing import Any

from depthnet.drone.base import open_drone, scheme_of
from depthnet.follow.config import ControlConfigError, control_configs
from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.follow.safety import SafetyConfig
from depthnet.follow.target import POLICIES, parse_target
from depthnet.follow.tracker import ByteTracker, TrackerConfig
from depthnet.runtime.detector import COCO_NAMES, YoloDetector
from depthnet.runtime.onnx_runtime import PROVIDERS
from depthnet.station.box_stream import BoxStream, is_stream
from depthnet.station.boxes import BoxIndex
from depthnet.station.flight import ON_EXIT, Flight
from depthnet.station.live import Tracking

__all__ = [
    "add_live_arguments",
    "build_tracking",
    "check_control_flags",
    "close_live",
    "open_boxes",
    "parse_classes",
]

CONTROLLER = ControllerConfig()  # the one home of the defaults: the dataclasses' fields
SAFETY = SafetyConfig()
#: controller flags -> ControllerConfig fields
CONTROLLER_FLAGS = {"d_desired": "--d-desired", "k_psi": "--k-psi", "k_p": "--k-p"}
#: controller fields set from the tracker flags -> the flag named in their errors
TRACKER_FLAGS = {"target": "--target", "follow_ids": "--tracker", "id_memory": "--track-buffer"}
TRACKER = TrackerConfig()
#: SafetyConfig field -> help (units; the default is appended from the dataclass)
SAFETY_HELP = {
    "max_speed": "fastest velocity setpoint, m/s; a position setpoint lies at most max-speed x 1 s away",
    "max_yaw_rate": "fastest yaw rate, deg/s",
    "min_distance": "no setpoint nearer the person than this, m (horizontal, drone centre to the estimate)",
    "geofence": "with odometry: no setpoint farther than this from the start, m",
    "distance_jump": "a read-out jumping more than this between two frames of the target moves the yaw only, m",
    "obstacle_distance": "no motion towards a depth point nearer than this, m",
    "blind_speed": "fastest motion outside the camera's field of view (backwards, sideways), m/s",
    "lost_land_s": "land after this long without a target, s",
    "frame_timeout_s": "hold after this long without a frame, s",
    "link_land_s": "land after this long without a frame, s",
    "tau_s": "velocity law: position time constant, s",
    "tau_yaw_s": "velocity law: yaw time constant, s",
    "guard_tau_s": "time constant of the min-distance and obstacle barriers, s",
    "obstacle_band": "depth points this far above or below the camera are obstacles, m",
    "obstacle_memory_s": "obstacle points out of view are remembered this long (with odometry), s",
}


def _number(text: str) -> float | str:
    """A controller / safety flag's value: a float where it parses, else the text, which the one
    validation (`check_control_flags`) refuses naming the flag."""
    try:
        return float(text)
    except ValueError:
        return text


def safety_flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _flag(group: str, name: str) -> str:
    if group != "controller":
        return safety_flag(name)
    return CONTROLLER_FLAGS.get(name) or TRACKER_FLAGS.get(name) or f"--{name}"


def check_control_flags(args: argparse.Namespace, frame: str = "body"):
    """(ControllerConfig, SafetyConfig) of the flags through the one validation
    (`depthnet.follow.config.control_configs`); `ControlConfigError` naming the flag."""
    controller = {name: getattr(args, name) for name in CONTROLLER_FLAGS}
    tracker = getattr(args, "tracker", "off") == "on"
    if getattr(args, "target", None) is not None:
        controller["target"] = str(args.target)
    if tracker:  # the controller follows one track id, wanted as long as the tracker keeps it
        controller.update(follow_ids=True, id_memory=args.track_buffer)
    elif getattr(args, "target", None) is not None and args.target.kind == "id":
        raise ControlConfigError(f"--target {args.target}: a track id needs the tracker (--tracker on)")
    if frame == "body":
        controller.update(frame="body", offset="bearing")
    safety = {f.name: getattr(args, f.name) for f in fields(SafetyConfig)}
    return control_configs(controller, safety, key=_flag)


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


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _target(text: str):
    try:
        return parse_target(text, "--target")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--target: ")) from None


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
        "--depth-rate",
        choices=("auto", "every", "newest"),
        default="auto",
        help="every: the depth network on every frame before its line (reproducible lines); newest: the "
        "detector (or boxes) and the controller on every frame, the depth network in its own thread on "
        "the newest frame it can take, each box read out on the newest depth map (skipped frames and "
        "the depth map's age are reported); auto (default): newest for cameras, live streams and "
        "--realtime, every for files, folders and synthetic",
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
        help="udp://HOST:PORT: an alias of --drone udp://HOST:PORT (JSON datagrams at --setpoint-hz, "
        "through the safety supervisor; implies --control)",
    )
    g.add_argument(
        "--tracker",
        choices=("on", "off"),
        default="on",
        help="the multi-object tracker (ByteTrack-style, depthnet.follow.tracker) on every frame's boxes: "
        "each box of a confirmed track gets a track_id, and the controller follows one id from acquisition "
        "(default on; off: no ids, the controller picks by IoU with its last box)",
    )
    g.add_argument(
        "--track-buffer",
        type=_count,
        default=TRACKER.track_buffer,
        help=f"frames a lost track is kept, and its id stays the target's ({TRACKER.track_buffer})",
    )
    g.add_argument(
        "--target",
        type=_target,
        default=None,
        help=f"whom to follow when the controller has no target: {', '.join(POLICIES)} or id=N "
        "(default: nearest with the tracker, score without; simulate's target= key)",
    )
    c = CONTROLLER
    g.add_argument(
        "--d-desired", type=_number, default=c.d_desired, help=f"stand-off distance, m ({c.d_desired:g})"
    )
    g.add_argument("--k-psi", type=_number, default=c.k_psi, help=f"controller yaw gain K_psi ({c.k_psi:g})")
    g.add_argument("--k-p", type=_number, default=c.k_p, help=f"controller position gain K_p ({c.k_p:g})")
    f = p.add_argument_group("flight: the drone and the safety supervisor (docs/tracking.md)")
    f.add_argument(
        "--drone",
        default="none",
        help="the drone: none (compute and record, send nothing; default), sim (a simulated vehicle), "
        "udp://HOST:PORT, mavlink:CONNECTION, tello://HOST; a drone other than none turns the controller "
        "on, with the safety supervisor between it and the drone",
    )
    f.add_argument(
        "--on-exit",
        choices=ON_EXIT,
        default=None,
        help="what the drone does when the run ends (the source's end, Ctrl-C, SIGTERM, an error): "
        "land (default) or hover (refused for tello)",
    )
    f.add_argument("--takeoff", action="store_true", help="arm and take off before the first frame")
    f.add_argument("--takeoff-alt", type=positive, default=1.2, help="take-off altitude, m (1.2)")
    f.add_argument("--setpoint-hz", type=positive, default=20.0, help="velocity setpoints a second (20)")
    for fld in fields(SafetyConfig):
        default = getattr(SAFETY, fld.name)
        f.add_argument(
            safety_flag(fld.name),
            type=_number,
            default=default,
            help=f"{SAFETY_HELP[fld.name]} ({default:g})",
        )
    g.add_argument(
        "--track-label",
        action="append",
        default=None,
        help="box label the controller may follow (repeatable; default: every box of the frame)",
    )
    o = p.add_argument_group("live view and flight record (docs/tracking.md, docs/flying.md)")
    o.add_argument(
        "--view",
        metavar="HOST:PORT",
        help="serve the live view (Foxglove WebSocket: camera, colourised depth, boxes with track ids and "
        "distances, drone pose, mode, command, safety); 127.0.0.1:8765 for this machine, 0.0.0.0:8765 "
        "for the network; needs the [view] extra",
    )
    o.add_argument(
        "--record",
        metavar="FILE.mcap",
        help="write the run into one MCAP file of ROS 2 messages (/camera/image, /depth/image 32FC1, "
        "/detections with track ids, /target, /command, /drone/pose, /safety), finished after Ctrl-C or "
        "SIGTERM too; depthnet replay FILE.mcap re-runs it; needs the [view] extra",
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
    drone_url = _drone_url(args)
    control = args.control or args.commands is not None or drone_url is not None
    if (args.takeoff or args.on_exit) and drone_url is None:
        raise ValueError("--takeoff and --on-exit need --drone URL (a drone to fly)")
    if args.track_label and not control:
        raise ValueError("--track-label needs --control or --commands")
    track = args.tracker == "on"
    if args.target is not None and not control:
        raise ValueError("--target needs --control, --commands or --drone (a controller to choose)")
    if args.detector is None and not control and not track and not (args.view or args.record):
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
    controller = flight = None
    if control:
        frame = "body"
        if drone_url is not None:
            flight = open_flight(args, drone_url)  # the flags checked before the link comes up
            try:
                flight.connect()
            except (OSError, ValueError) as e:  # an unknown host, a port in use: the flag named
                flag = "--commands" if args.drone in (None, "none") else "--drone"
                text = str(e).removeprefix(f"{drone_url}: ").removeprefix(f"{drone_url!r}: ")
                raise ValueError(f"{flag} {drone_url}: {text}") from e
            try:
                flight.start()  # takes off when asked: the frame is the one the odometry allows after it
            except BaseException:
                flight.finish("start failed")  # a failed take-off or Ctrl-C in it still lands
                raise
            frame = flight.frame
        config, _ = check_control_flags(args, frame)
        controller = TrackingController(config)
    labels = frozenset(args.track_label) if args.track_label else None
    tracker = ByteTracker(TrackerConfig(track_buffer=args.track_buffer)) if track else None
    tracking = Tracking(
        detector=detector,
        controller=controller,
        track_labels=labels,
        flight=flight,
        tracker=tracker,
    )
    return tracking


def _drone_url(args: argparse.Namespace) -> str | None:
    """The drone to fly (None: no flight): ``--drone``, else ``--commands`` (an alias of
    ``--drone udp://...``: its datagrams, like every command, pass the safety supervisor)."""
    drone = None if args.drone in (None, "none") else args.drone
    if args.commands is not None:
        if drone is not None and drone != args.commands:
            raise ValueError(f"--commands {args.commands} and --drone {args.drone}: give one drone")
        drone = args.commands
    return drone


def open_flight(args: argparse.Namespace, url: str) -> Flight:
    """The `Flight` of ``--drone`` with the safety flags (checked) and the exit action."""
    scheme = scheme_of(url)
    on_exit = args.on_exit or "land"
    if on_exit == "hover" and scheme == "tello":
        raise ValueError("--on-exit hover: a Tello has no hold mode to hover in; use --on-exit land")
    _, safety = check_control_flags(args)
    # the adapter's own last guard (`DroneAdapter.clamp`) holds the same bounds as the supervisor
    adapter = open_drone(
        url,
        setpoint_hz=args.setpoint_hz,
        max_speed=safety.max_speed,
        max_yaw_rate=math.radians(safety.max_yaw_rate),
    )
    return Flight(adapter, safety, on_exit=on_exit, takeoff_alt=args.takeoff_alt if args.takeoff else None)


def close_live(boxes: Any, tracking: Tracking | None) -> None:
    """Stop the boxes reader and end the flight (what `open_boxes` / `build_tracking` opened)."""
    if isinstance(boxes, BoxStream):
        boxes.close()
    if tracking is not None and tracking.flight is not None:
        tracking.flight.finish("closed")
