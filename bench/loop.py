"""The live loop at the drone's 480x640, per stage and end to end, and its rates in both depth modes.

    python bench/loop.py [--models depthnet_b0 depthnet_b4] [--runs 5 --warmup 1]
                         [--backend onnx openvino torch] [--precision auto fp32 bf16]
                         [--model runs/quickstart/model.onnx ... [--precision auto bf16]]
                         [--seconds 10] [--fps 30] [--setpoint-hz 20]
                         [--detector yolo.onnx] [--threads N] [--json FILE]

One frame of the closed-loop simulation (`depthnet.sim`: a room with a pedestrian 2 m ahead,
480x640, the paper's focal) goes through the ground station's loop, the stages of [Part 2 §2.4-2.5, §3.1]:

- ``detector``: `depthnet.runtime.detector.YoloDetector` (letterbox, ONNX Runtime - or OpenVINO in
  ``--precision`` with ``--backend openvino`` -, decode, NMS);
- ``depth``: the depth model's ``predict`` (ONNX Runtime fp32 with the pre-processing embedded,
  as exported for the ground station; ``--backend openvino``: `OpenVinoDepthModel` on the same
  file, static at the frame size, ``--precision`` fp32 or bf16; ``--backend torch``:
  `TorchDepthModel` in ``--precision``);
- ``readout``: the 17-point distance, D_XY and the bearing of the pedestrian's box;
- ``obstacles``: the safety supervisor's obstacle scan of the depth map
  (`depthnet.follow.obstacles.obstacle_points`, the pedestrian's box excluded);
- ``control``: one `TrackingController` step;
- ``loop``: the five in sequence, as one supervised control step runs them.

Every network of ``--models`` is randomly initialised (latency does not depend on the weights;
no accuracy is measured). ``--model FILE`` instead times the user's own models (a checkpoint, an
``.onnx``, an OpenVINO ``.xml`` or a saved folder) as the ground station runs them: opened by
`depthnet.runtime.loader.open_model` with ``backend`` and ``precision`` ``auto``, so an int8
variant with its measured error beside an ``.onnx`` runs where ``auto`` picks it on this CPU
(`depthnet.runtime.auto`); the row names what ran and the choice's reason. Several
``--precision`` values time each model (or each ``--backend`` of the random networks) in each,
side by side in one run (``--precision auto bf16``: ``auto``'s int8 variant against bf16). No detector weights ship, so without ``--detector`` the detector is a stand-in built
here: a YOLOv8n-sized convolutional network (stride-8/16/32 heads, 8400 anchors, the v8 output
layout (1, 84, 8400), about the 8.7 GFLOPs ultralytics gives YOLOv8n at 640x640; the FLOPs
are printed) with its class scores biased low, so that, as for a frame with one person, almost
nothing passes the threshold and NMS has little to do. The read-out and the controller use the
renderer's box of the pedestrian. Stages are timed round-robin (each round runs every stage once)
so they share the background load of these shared machines; the loop rate is 1000 / loop ms, and
``loop / depth`` the cost of the loop relative to the network alone, both from the same run.

**Rates** (``--seconds`` > 0): then the ground station's own loop (`depthnet.station.runner.run`)
runs for ``--seconds`` on a stream of the same frame played at ``--fps`` (a newest-frame source,
as a drone's video is), with the detector in the loop (the stand-in's cost, the renderer's box
of the pedestrian as its output), the controller in the body frame and a flight (the safety
supervisor and the ``none`` drone adapter, whose sender thread streams at ``--setpoint-hz``),
once with ``--depth-rate every`` (the depth network on every frame the loop takes: the
sequential rate) and once with ``--depth-rate newest`` (the detector and the controller on every
frame, the depth network in its worker on the newest frame). Each run reports the detector,
depth, control and setpoint rates of its summary, the frames the depth worker skipped and the
depth map's median age.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from io import StringIO
from pathlib import Path

import torch
from torch import nn

from depthnet.drone.base import open_drone
from depthnet.export.exporter import export_onnx
from depthnet.export.variants import time_interleaved
from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.follow.measure import measure_boxes
from depthnet.follow.obstacles import obstacle_points
from depthnet.follow.safety import SafetyConfig
from depthnet.follow.types import Detection
from depthnet.models import build_model, count_flops
from depthnet.runtime.detector import YoloDetector
from depthnet.runtime.loader import open_model
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.runtime.torch_runtime import TorchDepthModel
from depthnet.sim import SimConfig, Simulation
from depthnet.station.flight import Flight
from depthnet.station.live import Tracking
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import Frame, FrameSource, NewestFrameSource

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/, also when loaded by path
from benchargs import count, seconds  # noqa: E402
from deploy_paths import cpu_name  # noqa: E402

from depthnet.runtime.cpu import detect  # noqa: E402

STAGES = ("detector", "depth", "readout", "obstacles", "control", "loop")
DEPTH_RATES = ("every", "newest")
RATES = ("detector_hz", "depth_hz", "control_hz", "setpoint_hz")


def _conv(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Module:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2), nn.SiLU())


class StandInYolo(nn.Module):
    """A YOLOv8n-sized detector with random weights and the v8 output layout (1, 4 + C, N)."""

    def __init__(self, classes: int = 80, width: tuple[int, ...] = (16, 32, 64, 128, 256)) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = width
        self.stem = nn.Sequential(_conv(3, c1, 2), _conv(c1, c2, 2), *(_conv(c2, c2) for _ in range(3)))
        self.p3 = nn.Sequential(_conv(c2, c3, 2), *(_conv(c3, c3) for _ in range(4)))
        self.p4 = nn.Sequential(_conv(c3, c4, 2), *(_conv(c4, c4) for _ in range(4)))
        self.p5 = nn.Sequential(_conv(c4, c5, 2), _conv(c5, c5), _conv(c5, c5))
        self.heads = nn.ModuleList(
            nn.Sequential(_conv(c, 64), _conv(64, 64), nn.Conv2d(64, 4 + classes, 1)) for c in (c3, c4, c5)
        )
        for head in self.heads:
            nn.init.constant_(head[-1].bias[4:], -8.0)  # class logits: scores ~3e-4, below any threshold

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        side = x.shape[-1]
        p3 = self.p3(self.stem(x))
        p4 = self.p4(p3)
        p5 = self.p5(p4)
        outs = [head(p).flatten(2) for head, p in zip(self.heads, (p3, p4, p5))]
        out = torch.cat(outs, dim=2)
        return torch.cat([out[:, :4].sigmoid() * side, out[:, 4:].sigmoid()], dim=1)


def stand_in_detector(path: Path, side: int) -> tuple[Path, float]:
    """Export `StandInYolo` at side x side to ``path``; returns (path, GFLOPs)."""
    torch.manual_seed(0)
    net = StandInYolo().eval()
    x = torch.zeros(1, 3, side, side)
    gflops = count_flops(net, x) / 1e9
    with torch.no_grad():
        import warnings

        with warnings.catch_warnings():  # the legacy exporter's deprecation notice
            warnings.simplefilter("ignore")
            torch.onnx.export(
                net, (x,), str(path), dynamo=False, opset_version=17, input_names=["images"],
                output_names=["output0"],
            )  # fmt: skip
    return path, gflops


def depth_model(name: str, backend: str, precision: str, args, workdir: Path, size: tuple[int, int]):
    """A randomly initialised depth network as the ground station runs it (exported once per model)."""
    path = workdir / f"{name}.onnx"
    if backend == "torch" or not path.exists():
        torch.manual_seed(0)
        net = build_model(name).eval()
        if backend == "torch":
            return TorchDepthModel(net, precision, threads=args.threads)
        export_onnx(net, path, embed_preprocessing=True)
    if backend == "openvino":
        from depthnet.runtime.openvino_runtime import OpenVinoDepthModel

        return OpenVinoDepthModel(path, precision, size=size, threads=args.threads, cache=False)
    return OnnxDepthModel(path, threads=args.threads)


def user_model(path: str, precision: str, args, workdir: Path, size: tuple[int, int]):
    """A model file as the ground station opens it (``auto`` backend, ``precision`` auto or
    explicit): (model, backend, precision, the detector's backend and precision, the choice's
    line). OpenVINO's compiled-model cache goes to the bench's temporary folder, not beside the
    user's file."""
    model = open_model(
        path, precision=precision, threads=args.threads, size=size, cache_dir=workdir / "openvino_cache"
    )
    choice = model.choice
    backend, precision = choice.backend, choice.precision
    det_backend = "openvino" if backend == "openvino" else "onnxruntime"
    det_precision = choice.hint if det_backend == "openvino" else "fp32"  # int8 depth: the float hint
    return model, backend, precision, det_backend, det_precision, choice.line()


def sample_frame(height: int, width: int):
    """(BGR frame, the pedestrian's box, SimConfig, drone pose) 2 m from a pedestrian in view."""
    cfg = SimConfig(
        image_size=(height, width),
        drone={"start": (3.586, 3.586), "yaw_deg": 45.0},  # the paper scenario's end: 2 m, facing it
    )
    sim = Simulation(cfg)
    frame, _, meta = sim.view()
    box = sim.true_box(meta)
    if box is None:
        raise RuntimeError("the pedestrian is not in the benchmark frame")
    return frame, box, cfg, sim.drone.pose


def bench_model(
    model, name: str, backend: str, precision: str, detector, args, frame, box, cfg, pose
) -> dict:
    controller = TrackingController(cfg.controller)
    fx = cfg.focal_px * frame.shape[1] / 640.0
    pitch = cfg.drone.pitch_down_deg
    state = {"depth": model.predict(frame), "t": 0.0}
    det = Detection(tuple(box), "person", 0.9)

    def readout():
        return measure_boxes(state["depth"], [det], focal=fx, readout=cfg.readout, pitch_down_deg=pitch)

    def obstacles():
        band = SafetyConfig().obstacle_band  # the supervisor's default, as the ground station scans
        return obstacle_points(state["depth"], fx, pitch_down_deg=pitch, exclude=[det.box], band=band)

    def control():
        state["t"] += cfg.control_period_s
        return controller.step(state["t"], pose, state["m"])

    state["m"] = readout()

    def loop():
        detector.detect(frame)
        state["depth"] = model.predict(frame)
        state["m"] = readout()
        obstacles()
        control()

    calls = {
        "detector": lambda: detector.detect(frame),
        "depth": lambda: model.predict(frame),
        "readout": readout,
        "obstacles": obstacles,
        "control": control,
        "loop": loop,
    }
    times = time_interleaved(calls, args.runs, args.warmup)  # stages share the load of the moment
    med = {s: statistics.median(times[s]) for s in STAGES}
    return {
        "model": name,
        "backend": backend,
        "precision": precision,
        "median_ms": med,
        "min_ms": {s: min(times[s]) for s in STAGES},
        "loop_hz": 1e3 / med["loop"],
        "depth_hz": 1e3 / med["depth"],
        "loop_over_depth": med["loop"] / med["depth"],
        "share_of_stages": {s: med[s] / sum(med[x] for x in STAGES[:-1]) for s in STAGES[:-1]},
        "providers": list(getattr(model, "providers", [])),
    }


class RepeatedFrame(FrameSource):
    """The benchmark frame, ``fps`` times a second for ``seconds`` (a stream to play in real time)."""

    name = "benchmark frame"

    def __init__(self, image, camera: dict, fps: float, seconds: float) -> None:
        self.image, self.camera, self.fps = image, camera, float(fps)
        self.n = max(1, round(seconds * fps))

    def __iter__(self):
        for i in range(self.n):
            yield Frame(i, i / self.fps, self.image, camera=self.camera)
        self.end_reason = f"{self.n} frames played"


class BoxDetector:
    """The detector's cost on every frame, the renderer's box of the pedestrian as its output
    (the stand-in's random weights detect nothing)."""

    def __init__(self, detector: YoloDetector, box) -> None:
        self.detector, self.box = detector, tuple(float(v) for v in box)

    def __call__(self, image) -> list[Detection]:
        self.detector.detect(image)
        return [Detection(self.box, "person", 0.9)]


def loop_rates(model, detector, mode: str, args, frame, box, cfg) -> dict:
    """The ground station's loop (`depthnet.station.runner.run`) for ``--seconds`` in ``mode``
    (``--depth-rate``): its detector, depth, control and setpoint rates (module docstring)."""
    camera = {"focal": cfg.focal_px * frame.shape[1] / 640.0, "pitch_down_deg": cfg.drone.pitch_down_deg}
    flight = Flight(open_drone("none", setpoint_hz=args.setpoint_hz), SafetyConfig(), on_exit="land")
    flight.connect()
    tracking = Tracking(
        detector=BoxDetector(detector, box),
        controller=TrackingController(ControllerConfig(frame="body", offset="bearing")),
        flight=flight,
    )
    flight.start()
    source = NewestFrameSource(RepeatedFrame(frame, camera, args.fps, args.seconds), pace=True)
    summary = run(
        model, source, options=RunnerOptions(log_every=0, depth_rate=mode), tracking=tracking, log=StringIO()
    )
    live = summary.live
    return {
        "mode": mode,
        **{k: live[k] for k in RATES},
        "frames": summary.frames_received,
        "frames_dropped": live.get("source_dropped", 0),  # frames the loop itself had no time for
        "depth_skipped": live.get("depth_skipped"),  # frames the depth worker had no time for
        "depth_age_ms_p50": live.get("depth_age_ms_p50"),
        "control_modes": live.get("control_modes"),
        "interventions": summary.interventions,  # the supervisor's, e.g. frame_timeout_hold on a slow loop
        "loop_s": live["loop_s"],
    }


def time_model(model, name, backend, precision, detector, args, frame, box, cfg, pose, log) -> dict:
    """One model's row: the stage times, then (``--seconds`` > 0) the loop's rates in both depth modes."""
    row = bench_model(model, name, backend, precision, detector, args, frame, box, cfg, pose)
    m = row["median_ms"]
    log(
        f"{name} ({backend} {precision}): detector {m['detector']:.1f} ms, depth {m['depth']:.1f} ms, "
        f"read-out {m['readout']:.3f} ms, obstacles {m['obstacles']:.2f} ms, control {m['control']:.3f} ms -> loop {m['loop']:.1f} ms "
        f"({row['loop_hz']:.2f} Hz; depth alone {row['depth_hz']:.2f} Hz; loop/depth {row['loop_over_depth']:.2f})"
    )
    row["rates"] = []
    for mode in DEPTH_RATES if args.seconds > 0 else ():
        r = loop_rates(model, detector, mode, args, frame, box, cfg)
        log(
            f"  --depth-rate {mode}: detector {r['detector_hz']:.2f} Hz, depth {r['depth_hz']:.2f} Hz, "
            f"control {r['control_hz']:.2f} Hz, setpoints {r['setpoint_hz']:.2f} Hz; "
            f"interventions {r['interventions']} (load average {os.getloadavg()[0]:.1f})"
        )
        row["rates"].append(r)
    return row


def rates_markdown(rows: list[dict]) -> str:
    lines = [
        "| model | --depth-rate | detector Hz | depth Hz | control Hz | setpoint Hz | frames dropped | depth skipped | depth age p50 ms |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for m in r["rates"]:

            def f(v, spec=".2f"):
                return "-" if v is None else format(v, spec)

            lines.append(
                f"| {r['model']} ({r['backend']} {r['precision']}) | {m['mode']} | {f(m['detector_hz'])} | "
                f"{f(m['depth_hz'])} | {f(m['control_hz'])} | {f(m['setpoint_hz'])} | {m['frames_dropped']} of "
                f"{m['frames']} | {f(m['depth_skipped'], 'd')} | {f(m['depth_age_ms_p50'], '.0f')} |"
            )
    return "\n".join(lines) + "\n"


def markdown(rows: list[dict], note: str) -> str:
    lines = [
        "| model | detector ms | depth ms | read-out ms | obstacles ms | control ms | loop ms | loop Hz | depth alone Hz | loop / depth |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        m = r["median_ms"]
        lines.append(
            f"| {r['model']} ({r['backend']} {r['precision']}) | {m['detector']:.1f} | {m['depth']:.1f} | {m['readout']:.3f} | "
            f"{m['obstacles']:.2f} | {m['control']:.3f} | {m['loop']:.1f} | {r['loop_hz']:.2f} | {r['depth_hz']:.2f} | {r['loop_over_depth']:.2f} |"
        )
    rates = rates_markdown(rows) if any(r.get("rates") for r in rows) else ""
    return "\n".join(lines) + "\n\n" + (rates + "\n" if rates else "") + f"{note}\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/loop.py", description=__doc__.split("\n")[0])
    p.add_argument(
        "--models", nargs="+", default=["depthnet_b0", "depthnet_b4"], help="depth networks (random init)"
    )
    p.add_argument(
        "--model", nargs="+", metavar="FILE",
        help="your models (checkpoint, .onnx, .xml, saved folder) as the ground station runs them "
        "(backend and precision auto, an int8 variant beside an .onnx included); replaces --models and --backend",
    )  # fmt: skip
    p.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument("--runs", type=count(1), default=5, help="timed rounds (median reported)")
    p.add_argument("--warmup", type=count(0), default=1)
    p.add_argument(
        "--backend", nargs="+", choices=("onnx", "openvino", "torch"), default=["onnx", "openvino"],
        help="runtimes of the depth network (and the detector: ONNX Runtime, or OpenVINO with openvino)",
    )  # fmt: skip
    p.add_argument(
        "--precision",
        nargs="+",
        choices=("auto", "fp32", "bf16"),
        default=["auto"],
        help="openvino / torch: depth (and detector) precisions, each timed; auto: bf16 where the CPU runs it "
        "natively, else fp32 (ONNX Runtime: fp32, the exported file's); with --model, what depthnet.load "
        "would run (an int8 variant where auto picks it)",
    )
    p.add_argument(
        "--seconds", type=seconds, default=10.0, help="each rate run of the loop (0: stage times only)"
    )
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of the stream in the rate runs")
    p.add_argument("--setpoint-hz", type=float, default=20.0, help="the drone adapter's setpoint rate")
    p.add_argument("--detector", help="a YOLO ONNX model (default: the random YOLOv8n-sized stand-in)")
    p.add_argument("--detector-side", type=int, default=640, help="input side of the stand-in detector")
    p.add_argument("--threads", type=int, default=None, help="intra-op threads (default: the runtimes')")
    p.add_argument("--json", help="write the numbers here")
    p.add_argument("--out-md", help="write the markdown table here")
    args = p.parse_args(argv)
    for path in args.model or []:
        if not Path(path).exists():
            p.error(f"--model: {path}: no such file or folder")

    h, w = args.size
    log = lambda s: print(s, flush=True)  # noqa: E731
    import onnxruntime as ort

    features = detect()
    float_precision = features.float_precision
    machine = (
        f"{cpu_name()} ({features.class_label}), {os.cpu_count()} logical CPUs; "
        f"torch {torch.__version__}, onnxruntime {ort.__version__}, threads {args.threads or 'default'}; "
        f"load average at start {os.getloadavg()[0]:.1f}"
    )
    log(f"machine: {machine}")
    log(f"cpu: {features.describe()}")
    frame, box, cfg, pose = sample_frame(h, w)
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        if args.detector:
            det_path, gflops, det_desc = Path(args.detector), None, args.detector
        else:
            det_path, gflops = stand_in_detector(workdir / "stand_in_yolo.onnx", args.detector_side)
            det_desc = f"random YOLOv8n-sized stand-in, {args.detector_side}x{args.detector_side}, {gflops:.2f} GFLOPs"
        if args.backend == ["onnx"] and "bf16" in args.precision and not args.model:
            p.error("--precision: an ONNX Runtime model runs in the precision it was exported in (fp32 here)")
        log(f"frame {h}x{w}, pedestrian box {[round(v) for v in box]}; detector: {det_desc}")
        rows = []
        for path in args.model or []:
            timed: set[tuple[str, str]] = set()
            for asked in dict.fromkeys(args.precision):
                model, backend, precision, det_backend, det_precision, line = user_model(
                    path, asked, args, workdir, frame.shape[:2]
                )
                if (backend, precision) in timed:  # auto chose what another --precision asks for
                    log(f"{path} (--precision {asked}): {backend} {precision}, timed already")
                    continue
                timed.add((backend, precision))
                log(f"{path} (--precision {asked}): {line}")
                detector = YoloDetector(
                    det_path, threads=args.threads, backend=det_backend, precision=det_precision
                )
                row = time_model(
                    model, Path(path).name, backend, precision, detector, args, frame, box, cfg, pose, log
                )
                row["choice"] = line
                rows.append(row)
        for backend in [] if args.model else args.backend:
            precisions = dict.fromkeys(
                "fp32" if backend == "onnx" else (float_precision if asked == "auto" else asked)
                for asked in args.precision
            )  # ONNX Runtime runs the exported file's fp32 whatever was asked
            for precision in precisions:
                det_backend = "openvino" if backend == "openvino" else "onnxruntime"
                det_precision = precision if det_backend == "openvino" else "fp32"
                detector = YoloDetector(
                    det_path, threads=args.threads, backend=det_backend, precision=det_precision
                )
                for name in args.models:
                    model = depth_model(name, backend, precision, args, workdir, frame.shape[:2])
                    rows.append(
                        time_model(
                            model, name, backend, precision, detector, args, frame, box, cfg, pose, log
                        )
                    )
    machine_end = f"load average at the end {os.getloadavg()[0]:.1f}"
    log(machine_end)
    note = (
        f"{h}x{w} frames, medians of {args.runs} round-robin rounds after {args.warmup} warm-up; "
        f"{'the models given, backend and precision auto' if args.model else 'random-init weights'}; "
        f"detector: {det_desc}; rate runs: {args.seconds:g} s each of a {args.fps:g} Hz stream, "
        f"setpoints at {args.setpoint_hz:g} Hz; machine: {machine}; {machine_end}."
    )
    md = markdown(rows, note)
    print(md)
    if args.out_md:
        Path(args.out_md).write_text(md)
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "machine": machine,
                    "load_average_end": os.getloadavg()[0],
                    "cpu_features": features.to_dict(),
                    "size": [h, w],
                    "detector": det_desc,
                    "detector_gflops": gflops,
                    "rows": rows,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
