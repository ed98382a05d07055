"""``depthnet sim-vehicle``: the command line of `depthnet.sim.mavlink_vehicle.SimVehicle`.

    depthnet sim-vehicle [--scenario paper] [--mavlink tcpin:127.0.0.1:5760] [--http 127.0.0.1:8090]
                         [--boxes udp://127.0.0.1:PORT] [--camera rgb|depth] [--out DIR]
    depthnet sim-vehicle --write-decoder decoder.onnx

Bad input (a scenario that does not exist, a host off loopback, a bad number) is an error naming
the flag, exit status 2, before any link opens. The last line of standard output is the summary
as JSON (also ``--out``/summary.json, with the trace in ``--out``/trace.jsonl).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from depthnet.sim.camera_stream import write_depth_decoder
from depthnet.sim.loop import SimConfig
from depthnet.sim.mavlink_vehicle import CAMERAS, SimVehicle


def scenario_config(
    configs: str | Path, name: str, size: tuple[int, int] | None = None, seed: int | None = None
) -> SimConfig:
    """``configs``/sim/NAME.yaml as a `SimConfig` (``size``: H, W of the camera; ``seed``)."""
    import yaml

    path = Path(configs) / "sim" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ValueError(f"--scenario {name!r}: no configs/sim/{name}.yaml; known: {', '.join(known)}")
    d = yaml.safe_load(path.read_text())
    extra: dict[str, Any] = {}
    if size is not None:
        extra["image_size"] = list(size)
    if seed is not None:
        extra["seed"] = int(seed)
    return SimConfig.from_dict(d, **extra)


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW, e.g. 120x160, got {text!r}") from None
    return h, w


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="depthnet sim-vehicle",
        description="The simulator as a MAVLink vehicle on loopback: MAVLink (ArduCopter-like), the "
        "camera as MJPEG over HTTP, the true boxes as the ground station's JSON lines over UDP "
        "(docs/simulation.md, docs/flying.md).",
    )
    ap.add_argument("--scenario", default="paper", help="configs/sim/NAME.yaml (default paper)")
    ap.add_argument("--size", type=_size, default=None, help="HxW of the camera (default: the scenario's)")
    ap.add_argument("--seed", type=int, default=None, help="the scenario's seed (default its own)")
    ap.add_argument(
        "--mavlink",
        default="tcpin:127.0.0.1:5760",
        help="the vehicle's pymavlink connection: tcpin:127.0.0.1:PORT (default port 5760; the ground "
        "station: --drone mavlink:tcp:127.0.0.1:PORT) or udpout:127.0.0.1:PORT (--drone mavlink:udpin:...)",
    )
    ap.add_argument("--http", default="127.0.0.1:8090", help="HOST:PORT of the MJPEG stream /stream.mjpg")
    ap.add_argument("--boxes", default=None, help="udp://127.0.0.1:PORT: send the true boxes there")
    ap.add_argument(
        "--camera", choices=CAMERAS, default="rgb", help="rgb (default) or depth (coded grey levels)"
    )
    ap.add_argument("--fps", type=float, default=10.0, help="camera frames a second (10)")
    ap.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality 1..100 (90)")
    ap.add_argument(
        "--on-ground", action="store_true", help="start on the floor, disarmed (default: airborne in GUIDED)"
    )
    ap.add_argument(
        "--duration", type=float, default=None, help="end after S s of flight (default: at the landing)"
    )
    ap.add_argument("--reference", type=float, default=2.0, help="the distance the controller holds, m (2)")
    ap.add_argument(
        "--steady-s", type=float, default=10.0, help="the steady window at the end of the flight, s (10)"
    )
    ap.add_argument("--out", default=None, help="write trace.jsonl and summary.json into this folder")
    ap.add_argument(
        "--write-decoder",
        default=None,
        metavar="PATH",
        help="write the ONNX model that decodes --camera depth into metres (for the ground station's --model) and exit",
    )
    return ap


def main(argv: list[str] | None = None, *, configs: str | Path) -> int:
    """The command line (`build_parser`); ``configs``: the configs/ folder of the scenarios
    (`depthnet.cli.config_dir`, which registers this command)."""
    args = build_parser().parse_args(argv)
    if args.write_decoder:
        print(f"[sim-vehicle] depth decoder: {write_depth_decoder(args.write_decoder)}")
        return 0
    try:
        cfg = scenario_config(configs, args.scenario, args.size, args.seed)
        vehicle = SimVehicle(
            cfg,
            mavlink=args.mavlink,
            http=args.http,
            boxes=args.boxes,
            camera=args.camera,
            fps=args.fps,
            jpeg_quality=args.jpeg_quality,
            airborne=not args.on_ground,
            duration_s=args.duration,
        )
        vehicle.start()
    except (ValueError, OSError) as e:
        print(f"depthnet sim-vehicle: error: {e}", file=sys.stderr)
        return 2

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        reason = vehicle.run()
    except KeyboardInterrupt:
        reason = vehicle.end_reason = "interrupted"
    finally:
        signal.signal(signal.SIGTERM, old)
        summary = vehicle.close()
    summary = {**summary, **vehicle.summary(args.reference, args.steady_s), "end": reason}
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "trace.jsonl", "w") as f:
            for rec in vehicle.trace:
                f.write(json.dumps(rec) + "\n")
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary), flush=True)
    return 0


__all__ = ["build_parser", "main", "scenario_config"]
