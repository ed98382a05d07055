"""``depthnet sim-vehicle``: the simulator as a MAVLink vehicle on loopback (software in the loop).

The simulated drone and room of a scenario (`depthnet.sim.loop.Simulation`: the same world,
dynamics and renderer as ``depthnet simulate``) run in real time behind three loopback links, so
that the unchanged ground station flies it as it would fly a real vehicle::

    depthnet sim-vehicle --scenario paper --mavlink tcpin:127.0.0.1:5760 \\
        --http 127.0.0.1:8090 --boxes udp://127.0.0.1:40001 --out runs/sitl
    depthnet ground-station --model model.onnx --source http://127.0.0.1:8090/stream.mjpg \\
        --boxes udp://127.0.0.1:40001 --drone mavlink:tcp:127.0.0.1:5760 --pitch -10

- **MAVLink** (pymavlink, system 1 component 1, an ArduCopter as its HEARTBEAT says:
  ``MAV_AUTOPILOT_ARDUPILOTMEGA``, ``MAV_TYPE_QUADROTOR``, so the adapter's ArduPilot path runs):
  a HEARTBEAT at 1 Hz (armed flag, ``custom_mode``); LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS and
  EXTENDED_SYS_STATE at the intervals asked with MAV_CMD_SET_MESSAGE_INTERVAL (nothing unasked,
  as ArduPilot); a COMMAND_ACK for every COMMAND_LONG: the interval, MAV_CMD_DO_SET_MODE (the
  ArduCopter mode numbers of `depthnet.drone.mavlink_modes`), MAV_CMD_COMPONENT_ARM_DISARM,
  MAV_CMD_NAV_TAKEOFF (armed, in GUIDED: a climb at ``climb_speed``), MAV_CMD_NAV_LAND (the LAND
  mode: the simulator's modelled descent, then disarmed on the floor); anything else
  ``MAV_RESULT_UNSUPPORTED``.
- **Setpoints**: SET_POSITION_TARGET_LOCAL_NED, obeyed while armed in GUIDED: a velocity (type
  mask with the position ignored) in MAV_FRAME_LOCAL_NED or a body frame
  (MAV_FRAME_BODY_NED / BODY_OFFSET_NED, FRD), with a yaw rate or a yaw; or a position target
  (with a yaw), flown by the first-order law of `depthnet.sim.drone` (``tau_pos_s``,
  ``tau_yaw_s``). The horizontal motion goes through `depthnet.sim.drone.Drone.fly` (its speed
  and yaw-rate limits, the walls, the scenario's disturbance); the vertical velocity moves the
  altitude. A setpoint older than ``setpoint_timeout_s`` (1 s) stops the drone (hover); BRAKE
  and LOITER hover too.
- **Camera**: the scenario's renderer from the drone's own pose, at ``fps``, served as MJPEG over
  HTTP (``multipart/x-mixed-replace``, ``http://HOST:PORT/stream.mjpg``: what OpenCV's
  VideoCapture, the ground station's ``--source URL``, reads). ``camera="rgb"``: the rendered
  colour image; ``camera="depth"``: the true depth coded as grey levels (``DEPTH_CODE_STEP`` m
  a level, as an RGB-D camera's depth stream, `depthnet.sim.camera_stream`), which
  `depthnet.sim.camera_stream.write_depth_decoder`'s ONNX model turns
  back into metres in the ground station: the whole loop then runs on the true depth, as
  ``depthnet simulate depth=oracle`` does, and the two can be compared.
- **Boxes**: with ``boxes=udp://HOST:PORT`` every frame's true person boxes (the renderer's, as
  ``depthnet simulate`` gives its controller) as one JSON line ``{"frame": k, "boxes": [{x1, y1,
  x2, y2, label, score}]}`` of the ground station's ``--boxes`` format, sent just before the
  frame, ``k`` counting the frames written to the newest HTTP client from 0 (the index the
  ground station gives the frames it reads from the stream).

Time. The scenario's clock starts at the first setpoint obeyed (the ground station flying);
before that the world stands still at t = 0. The run ends after ``duration_s`` of that clock, when
the vehicle has landed and disarmed after a flight, or on Ctrl-C / SIGTERM. ``out``: the trace
(``trace.jsonl``, one line per frame served: pose, speed, mode, the true distance to the
pedestrian as `depthnet.sim.loop` defines it) and ``summary.json`` (`tail_error`: the steady
distance error over the last ``steady_s`` of the flight, the setpoint rate, the fastest speed).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from depthnet.drone.mavlink_modes import ARDUCOPTER_MODES, IGNORE_YAW, IGNORE_YAW_RATE
from depthnet.follow.frames import ned_to_enu, yaw_map_to_ned, yaw_ned_to_map, yaw_rate_ned_to_map
from depthnet.follow.types import wrap_angle
from depthnet.sim.camera_stream import MjpegServer, encode_depth, host_port, loopback
from depthnet.sim.loop import SimConfig, Simulation

CAMERAS = ("rgb", "depth")
GUIDED, LAND, BRAKE, LOITER = (ARDUCOPTER_MODES[k] for k in ("GUIDED", "LAND", "BRAKE", "LOITER"))
# MAVLink numbers (common.xml)
FRAME_LOCAL_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 8, 9
MSG_SYS_STATUS, MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_EXTENDED_SYS_STATE = 1, 30, 32, 245
CMD_TAKEOFF, CMD_LAND, CMD_SET_MODE, CMD_ARM, CMD_SET_INTERVAL = 22, 21, 176, 400, 511
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4


def check_mavlink(text: str) -> str:
    """The vehicle's own pymavlink connection: ``tcpin:127.0.0.1:PORT`` (the ground station
    connects with ``mavlink:tcp:...``) or ``udpout:127.0.0.1:PORT`` (it listens with
    ``mavlink:udpin:...``, as for PX4 SITL)."""
    kind, _, rest = str(text).partition(":")
    if kind not in ("tcpin", "udpout"):
        raise ValueError(f"--mavlink: expected tcpin:127.0.0.1:PORT or udpout:127.0.0.1:PORT, got {text!r}")
    host_port("--mavlink", rest)
    return text


def tail_error(trace: list[dict[str, Any]], reference_m: float, steady_s: float) -> dict[str, Any]:
    """The steady distance error of a run: over the records of the last ``steady_s`` seconds
    (``t`` from the last record's back) that have a true distance, the mean |true distance -
    reference|, the mean distance and the number of records. The same function serves the
    MAVLink run's trace and ``depthnet simulate``'s (both have ``t`` and ``true_distance_m``)."""
    if not trace:
        return {"steady_state_error_m": None, "mean_distance_m": None, "steady_records": 0}
    end = float(trace[-1]["t"])
    d = [
        float(r["true_distance_m"])
        for r in trace
        if r["t"] >= end - steady_s and r["true_distance_m"] is not None
    ]
    if not d:
        return {"steady_state_error_m": None, "mean_distance_m": None, "steady_records": 0}
    return {
        "steady_state_error_m": round(float(np.mean(np.abs(np.asarray(d) - reference_m))), 4),
        "mean_distance_m": round(float(np.mean(d)), 4),
        "steady_records": len(d),
    }


# ----------------------------------------------------------------------------- the vehicle
class SimVehicle:
    """One scenario's drone as a MAVLink vehicle (module docstring). `start` opens the links and
    the threads, `run` waits for the end, `close` stops them and returns the summary."""

    def __init__(
        self,
        cfg: SimConfig,
        *,
        mavlink: str = "tcpin:127.0.0.1:5760",
        http: str = "127.0.0.1:8090",
        boxes: str | None = None,
        camera: str = "rgb",
        fps: float = 10.0,
        jpeg_quality: int = 90,
        airborne: bool = True,
        duration_s: float | None = None,
        climb_speed: float = 0.5,
        setpoint_timeout_s: float = 1.0,
        linger_s: float = 2.5,
        log=None,
    ) -> None:
        if camera not in CAMERAS:
            raise ValueError(f"--camera: must be one of {', '.join(CAMERAS)}, got {camera!r}")
        for name, v in (
            ("--fps", fps),
            ("climb_speed", climb_speed),
            ("setpoint_timeout_s", setpoint_timeout_s),
        ):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive number, got {v!r}")
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"--duration: must be positive, got {duration_s!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"--jpeg-quality: must be in 1..100, got {jpeg_quality!r}")
        self.device = check_mavlink(mavlink)
        self.http_address = host_port("--http", http)
        self.boxes_url = boxes
        if boxes is not None:
            from depthnet.udp import parse_url

            loopback("--boxes", parse_url(boxes)[0])
        self.cfg, self.camera, self.fps, self.quality = cfg, camera, float(fps), int(jpeg_quality)
        self.duration_s, self.climb_speed = duration_s, float(climb_speed)
        self.setpoint_timeout_s = float(setpoint_timeout_s)
        self.linger_s = float(linger_s)
        self.log = log or (lambda line: print(f"[sim-vehicle] {line}", flush=True))
        self.sim = Simulation(cfg)
        self.drone = self.sim.drone
        self.armed, self.mode = bool(airborne), GUIDED if airborne else ARDUCOPTER_MODES["STABILIZE"]
        if not airborne:
            self.drone.z = 0.0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.t0 = time.monotonic()
        self.clock0: float | None = None  # monotonic time of the first obeyed setpoint
        self.rates: dict[int, float] = {}
        self.setpoint: tuple[float, Any] | None = None
        self.takeoff_to: float | None = None
        self.velocity = (0.0, 0.0, 0.0)  # ENU, of the last physics step
        self.rate_map = 0.0
        self.trace: list[dict[str, Any]] = []
        self.setpoints = 0
        self.setpoint_times: list[float] = []
        self.commands: dict[str, int] = {}
        self.max_speed = 0.0
        self.flew = False
        self.end_reason = ""
        self.land_t: float | None = None
        self.conn = self.server = self.boxes = None
        self.heartbeat_now = threading.Event()  # an armed / mode change: a HEARTBEAT at once
        self.disarmed_at: float | None = None

    # ---- time -------------------------------------------------------------------------------
    def scenario_t(self, now: float | None = None) -> float:
        """Seconds of the scenario's clock (0 until the first obeyed setpoint)."""
        if self.clock0 is None:
            return 0.0
        return (time.monotonic() if now is None else now) - self.clock0

    # ---- links ------------------------------------------------------------------------------
    def start(self) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(self.device, source_system=1, source_component=1)
        if self.boxes_url is not None:
            from depthnet.udp import UdpCommandSender

            self.boxes = UdpCommandSender(self.boxes_url)
        self.server = MjpegServer(self.http_address, on_frame=self._send_boxes if self.boxes else None)
        self.http_address = self.server.server_address[:2]
        self.log(
            f"scenario {self.cfg.name}: MAVLink {self.device}, camera ({self.camera}) "
            f"http://{self.http_address[0]}:{self.http_address[1]}/stream.mjpg at {self.fps:g} fps"
            + (f", boxes {self.boxes_url}" if self.boxes_url else "")
            + (", airborne, armed, GUIDED" if self.armed else ", on the ground, disarmed")
        )
        for name, target in (("mavlink", self._mavlink_loop), ("camera", self._camera_loop)):
            t = threading.Thread(target=target, name=f"sim-vehicle {name}", daemon=True)
            t.start()
            self.threads.append(t)
        self.threads.append(self.server.serve())

    def run(self) -> str:
        """Block until the end (module docstring); returns why it ended."""
        while not self.stop.wait(0.1):
            t = self.scenario_t()
            if self.duration_s is not None and self.clock0 is not None and t >= self.duration_s:
                self.end_reason = f"{self.duration_s:g} s of flight"
            elif (
                self.flew
                and self.disarmed_at is not None
                and time.monotonic() - self.disarmed_at > self.linger_s
            ):  # the ground station has seen the disarmed HEARTBEATs (sent at once, then 1 Hz)
                self.end_reason = "landed and disarmed"
            else:
                continue
            break
        return self.end_reason or "stopped"

    def close(self) -> dict[str, Any]:
        self.stop.set()
        if self.server is not None:
            self.server.close()
        for t in self.threads:
            t.join(2.0)
        if self.conn is not None:
            self.conn.close()
        if self.boxes is not None:
            self.boxes.close()
        return self.summary()

    def _send_boxes(self, k: int, boxes: list[dict[str, Any]]) -> None:
        self.boxes.send({"frame": k, "boxes": boxes})

    # ---- MAVLink ----------------------------------------------------------------------------
    def _mavlink_loop(self) -> None:
        ml = self.conn.mav
        last = time.monotonic()
        next_hb, due = last, {}
        while not self.stop.is_set():
            now = time.monotonic()
            try:
                while (msg := self.conn.recv_match(blocking=False)) is not None:
                    self._handle(msg, now)
                self._physics(now, now - last)
                last = now
                if now >= next_hb or self.heartbeat_now.is_set():
                    self.heartbeat_now.clear()
                    base = 1 | (128 if self.armed else 0)  # CUSTOM_MODE_ENABLED | SAFETY_ARMED
                    ml.heartbeat_send(
                        2, 3, base, self.mode, 4 if self.armed else 3
                    )  # QUADROTOR, ARDUPILOTMEGA
                    next_hb = now + 1.0
                for msg_id, hz in list(self.rates.items()):
                    if hz > 0 and now >= due.get(msg_id, 0.0):
                        self._publish(msg_id, now)
                        due[msg_id] = max(due.get(msg_id, now) + 1.0 / hz, now)
            except (OSError, ConnectionError):  # no client yet (tcpin) or the peer went away
                pass
            self.stop.wait(0.004)

    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            name = {
                CMD_SET_INTERVAL: "interval",
                CMD_ARM: "arm",
                CMD_SET_MODE: "mode",
                CMD_TAKEOFF: "takeoff",
                CMD_LAND: "land",
            }
            key = name.get(int(msg.command), str(int(msg.command)))
            self.commands[key] = self.commands.get(key, 0) + 1
            self._ack(int(msg.command), self._command(msg))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            with self.lock:
                if not (self.armed and self.mode == GUIDED) or self.drone.landing:
                    return
                self.takeoff_to = None  # as ArduCopter: a setpoint ends a take-off
                self.setpoint = (now, msg)
                self.setpoints += 1
                self.setpoint_times.append(now)
                if self.clock0 is None:
                    self.clock0 = now
                    self.log("first setpoint: the scenario's clock starts")
                self.flew = True

    def _command(self, msg) -> int:
        c = int(msg.command)
        with self.lock:
            in_air = self.drone.z > 0.0
            if c == CMD_SET_INTERVAL:
                us = float(msg.param2)
                self.rates[int(msg.param1)] = 1e6 / us if us > 0 else 0.0
                return ACCEPTED
            if c == CMD_ARM:
                self.heartbeat_now.set()
                if msg.param1 == 1:
                    self.armed, self.disarmed_at = True, None
                    self.drone.landing = False
                    self.log("armed")
                    return ACCEPTED
                if in_air and int(msg.param2) != 21196:  # forced disarm only in the air
                    return DENIED
                self.armed, self.disarmed_at = False, time.monotonic()
                self.log("disarmed")
                return ACCEPTED
            if c == CMD_SET_MODE:
                mode = int(msg.param2)
                if mode not in ARDUCOPTER_MODES.values():
                    return UNSUPPORTED
                self._set_mode(mode)
                return ACCEPTED
            if c == CMD_TAKEOFF:
                if not (self.armed and self.mode == GUIDED) or in_air and self.drone.z >= float(msg.param7):
                    return FAILED
                self.takeoff_to = float(msg.param7)
                self.log(f"take-off to {self.takeoff_to:g} m")
                return ACCEPTED
            if c == CMD_LAND:
                self._set_mode(LAND)
                return ACCEPTED
            return UNSUPPORTED

    def _set_mode(self, mode: int) -> None:
        self.mode = mode
        self.heartbeat_now.set()
        self.setpoint = None
        if mode == LAND and self.armed:
            self.drone.landing = True
            self.land_t = self.scenario_t()
            self.takeoff_to = None
        self.log(f"mode {next(k for k, v in ARDUCOPTER_MODES.items() if v == mode)}")

    def _publish(self, msg_id: int, now: float) -> None:
        mav, boot = self.conn.mav, int((now - self.t0) * 1000) & 0xFFFFFFFF
        with self.lock:
            d, (ve, vn, vu), rate = self.drone, self.velocity, self.rate_map
            x, y, z, yaw = d.x, d.y, d.z, d.yaw
        if msg_id == MSG_LOCAL_POSITION_NED:  # the map (ENU: x East, y North) as NED, origin on the floor
            mav.local_position_ned_send(boot, y, x, -z, vn, ve, -vu)
        elif msg_id == MSG_ATTITUDE:
            mav.attitude_send(boot, 0.0, 0.0, yaw_map_to_ned(yaw), 0.0, 0.0, -rate)
        elif msg_id == MSG_SYS_STATUS:
            mav.sys_status_send(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0)
        elif msg_id == MSG_EXTENDED_SYS_STATE:
            state = 1 if z <= 0.0 else (4 if d.landing else (3 if self.takeoff_to is not None else 2))
            mav.extended_sys_state_send(0, state)

    # ---- physics ----------------------------------------------------------------------------
    def _command_velocity(self, now: float) -> tuple[float, float, float, float]:
        """(vx, vy, vz ENU, yaw rate CCW) the autopilot flies now (the lock held)."""
        d, cfg = self.drone, self.cfg.drone
        if self.takeoff_to is not None:
            return 0.0, 0.0, self.climb_speed, 0.0
        if self.mode != GUIDED or self.setpoint is None or now - self.setpoint[0] > self.setpoint_timeout_s:
            return 0.0, 0.0, 0.0, 0.0
        m = self.setpoint[1]
        mask = int(m.type_mask)
        if mask & 0b111 == 0:  # a position target (NED) flown by the first-order law
            px, py, pz = ned_to_enu(m.x, m.y, m.z)
            vx, vy, vz = (px - d.x) / cfg.tau_pos_s, (py - d.y) / cfg.tau_pos_s, (pz - d.z) / cfg.tau_pos_s
        else:
            vn, ve, vd = float(m.vx), float(m.vy), float(m.vz)
            if int(m.coordinate_frame) in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):  # FRD -> FLU -> map
                fx, fy, vz = vn, -ve, -vd
                c, s = math.cos(d.yaw), math.sin(d.yaw)
                vx, vy = c * fx - s * fy, s * fx + c * fy
            else:
                vx, vy, vz = ned_to_enu(vn, ve, vd)
        if not mask & IGNORE_YAW_RATE:
            rate = yaw_rate_ned_to_map(m.yaw_rate)
        elif not mask & IGNORE_YAW:
            rate = wrap_angle(yaw_ned_to_map(m.yaw) - d.yaw) / cfg.tau_yaw_s
        else:
            rate = 0.0
        return vx, vy, vz, rate

    def _physics(self, now: float, dt: float) -> None:
        if dt <= 0:
            return
        dt = min(dt, 0.1)
        with self.lock:
            d = self.drone
            x0, y0, z0 = d.x, d.y, d.z
            if not self.armed or (z0 <= 0.0 and self.takeoff_to is None):
                if d.landing and z0 <= 0.0 and self.armed:  # touched down in LAND: disarmed
                    self.armed, self.disarmed_at = False, time.monotonic()
                    self.heartbeat_now.set()
                    self.log("landed: disarmed")
                self.velocity, self.rate_map = (0.0, 0.0, 0.0), 0.0
                if not d.landing:
                    return
            vx, vy, vz, rate = self._command_velocity(now)
            if self.armed and (z0 > 0.0 or self.takeoff_to is not None):
                d.fly(self.scenario_t(now), dt, (vx, vy), rate)
                if not d.landing:
                    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
                    if speed > d.cfg.max_speed:  # the drone's speed limit, on the climb too
                        vz *= d.cfg.max_speed / speed
                    d.z = min(max(d.z + vz * dt, 0.0), self.cfg.room.size[2] - 0.3)
                    if self.takeoff_to is not None and d.z >= self.takeoff_to:
                        d.z, self.takeoff_to = self.takeoff_to, None
                        self.log(f"take-off done at {d.z:.2f} m")
            self.velocity = ((d.x - x0) / dt, (d.y - y0) / dt, (d.z - z0) / dt)
            self.rate_map = rate if self.armed else 0.0
            if self.armed:
                self.max_speed = max(self.max_speed, math.hypot(*self.velocity[:2]))

    # ---- camera -----------------------------------------------------------------------------
    def _camera_loop(self) -> None:
        import cv2

        period = 1.0 / self.fps
        next_t = time.monotonic()
        params = [int(cv2.IMWRITE_JPEG_QUALITY), self.quality]
        while not self.stop.is_set():
            with self.lock:
                t = self.scenario_t()
                self.sim.t = t
                frame, depth, meta = self.sim.view()
                rec = self._record(t, depth, meta)
            dets, _, _ = self.sim.people.boxes(meta, frame, None, self.cfg.detection.min_box_px)
            boxes = [
                {
                    "x1": b.box[0],
                    "y1": b.box[1],
                    "x2": b.box[2],
                    "y2": b.box[3],
                    "label": b.label,
                    "score": b.score,
                }
                for b in dets
            ]
            if self.camera == "depth":
                frame = encode_depth(depth)
            ok, jpeg = cv2.imencode(".jpg", frame, params)
            if ok:
                self.server.publish(jpeg.tobytes(), boxes)
            if self.clock0 is not None:
                self.trace.append(rec)
            next_t += period
            self.stop.wait(max(0.0, next_t - time.monotonic()))
            if next_t < time.monotonic() - period:  # a stall: no burst of frames after it
                next_t = time.monotonic()

    def _record(self, t: float, depth: np.ndarray, meta: dict[str, Any]) -> dict[str, Any]:
        d, person = self.drone, meta["people"][0]
        truth = self.sim.true_box(meta)
        true = self.sim.true_distance(depth, meta, truth)
        r = lambda v, n=4: None if v is None else round(float(v), n)  # noqa: E731
        return {
            "t": r(t),
            "x": r(d.x),
            "y": r(d.y),
            "z": r(d.z),
            "yaw_deg": r(math.degrees(d.yaw), 3),
            "speed_m_s": r(math.hypot(*self.velocity[:2])),
            "armed": self.armed,
            "mode": next(k for k, v in ARDUCOPTER_MODES.items() if v == self.mode),
            "landing": d.landing,
            "true_distance_m": r(true),
            "axis_distance_m": r(person["horizontal_distance"]),
            "true_bearing_deg": r(person["bearing_deg"], 3),
            "truth_box": truth,
        }

    # ---- summary ----------------------------------------------------------------------------
    def summary(self, reference_m: float = 2.0, steady_s: float = 10.0) -> dict[str, Any]:
        flight = [r for r in self.trace if not r["landing"]]  # before the land command
        times = self.setpoint_times
        gaps = np.diff(times) if len(times) > 1 else np.zeros(0)
        out = {
            "scenario": self.cfg.name,
            "end": self.end_reason or "stopped",
            "flight_s": round(float(flight[-1]["t"]), 3) if flight else 0.0,
            "reference_m": reference_m,
            "steady_s": steady_s,
            **tail_error(flight, reference_m, steady_s),
            "final_distance_m": flight[-1]["true_distance_m"] if flight else None,
            "setpoints_received": self.setpoints,
            "setpoint_rate_hz": round(float(len(gaps) / (times[-1] - times[0])), 3) if len(gaps) else 0.0,
            "largest_setpoint_gap_s": round(float(gaps.max()), 4) if len(gaps) else None,
            "commands": dict(self.commands),
            "max_speed_m_s": round(self.max_speed, 4),
            "landed": self.drone.z <= 0.0,
            "armed": self.armed,
            "frames_written": self.server.frames_written if self.server else 0,
            "camera": self.camera,
            "image_size": list(self.cfg.image_size),
        }
        return out


__all__ = ["CAMERAS", "SimVehicle", "check_mavlink", "tail_error"]
