"""One flight of the MAVLink adapter, as the ground station flies it with ``--takeoff``: connect,
take off, stream a map-frame velocity (``--vx``, East, asking for more than ``--max-speed``)
for ``--fly-s`` seconds, then land until disarmed; SIGTERM or Ctrl-C in mid-flight lands as
well (exit status 143 / 130). The last line of stdout is the adapter's stats as JSON.

Run by tests/test_drone_sitl.py against ArduCopter SITL:
``python tests/sitl_flight.py mavlink:tcp:127.0.0.1:5760 --fly-s 4``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from depthnet.drone import open_drone
from depthnet.follow.types import VelocityCommand


class Terminated(Exception):
    pass


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--takeoff-alt", type=float, default=1.2)
    ap.add_argument("--max-speed", type=float, default=0.5)
    ap.add_argument("--vx", type=float, default=1.0)
    ap.add_argument("--fly-s", type=float, default=4.0)
    ap.add_argument("--setpoint-hz", type=float, default=20.0)
    args = ap.parse_args()

    def on_term(signum, frame):
        raise Terminated(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_term)
    t0 = time.monotonic()
    drone = open_drone(
        args.url,
        max_speed=args.max_speed,
        setpoint_hz=args.setpoint_hz,
        log=lambda s: print(f"{time.monotonic() - t0:6.1f} {s}", flush=True),
    )
    status = 0
    try:
        drone.connect(15.0)
        drone.takeoff(args.takeoff_alt, timeout_s=120.0)
        print(f"{time.monotonic() - t0:6.1f} FLYING", flush=True)
        end = time.monotonic() + args.fly_s
        while time.monotonic() < end:
            drone.send(VelocityCommand(args.vx, 0.0, 0.0, 0.0, "map"))
            time.sleep(0.1)  # a 10 Hz "inference rate": the adapter streams at --setpoint-hz
        drone.send(VelocityCommand(hold=True))
        time.sleep(1.0)
    except (Terminated, KeyboardInterrupt) as e:
        print(f"{time.monotonic() - t0:6.1f} {type(e).__name__} {e}: landing", flush=True)
        status = 143 if isinstance(e, Terminated) else 130
    finally:
        try:
            drone.land(timeout_s=30.0)
        finally:
            stats = drone.stats()
            drone.close()
            print(json.dumps(stats), flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
