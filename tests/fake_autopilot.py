"""A stand-in autopilot on 127.0.0.1 for the MAVLink adapter's tests, written with pymavlink.

It speaks as system 1 component 1 (ArduPilot or PX4 by its HEARTBEAT's autopilot field), keeps
every message it receives (decoded by pymavlink, with its arrival time) for the tests to check,
answers SET_MESSAGE_INTERVAL and publishes LOCAL_POSITION_NED / ATTITUDE / SYS_STATUS /
EXTENDED_SYS_STATE at the requested rates (odometry only after ``odometry_after_s``, like an EKF
waiting for its origin), refuses to arm ``arm_refusals`` times with a STATUSTEXT reason, switches
modes, takes off, lands and disarms, and integrates the velocity setpoints it gets while armed in
its follow mode (GUIDED 4 / OFFBOARD) as a point mass that follows them at once. ``silent``
True is a radio link down: nothing is received or sent until it is False again.
"""

from __future__ import annotations

import math
import socket
import threading
import time

from pymavlink import mavutil

ML = mavutil.mavlink
GUIDED, LAND, BRAKE = 4, 9, 17
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeAutopilot:
    def __init__(
        self,
        *,
        transport: str = "udp",
        autopilot: str = "ardupilot",
        armed: bool = False,
        mode: int | None = None,
        altitude: float = 0.0,
        yaw: float = 0.0,
        odometry: bool = True,
        odometry_after_s: float = 0.0,
        arm_refusals: int = 0,
        first_heartbeat_after_s: float = 0.0,
    ) -> None:
        self.transport = transport
        self.port = free_port(socket.SOCK_STREAM if transport == "tcp" else socket.SOCK_DGRAM)
        if transport == "tcp":
            self.conn = mavutil.mavlink_connection(
                f"tcpin:127.0.0.1:{self.port}", source_system=1, source_component=1
            )
            self.url = f"mavlink:tcp:127.0.0.1:{self.port}"
        else:  # the vehicle sends to the ground station's udpin port, as PX4 SITL does to 14550
            self.conn = mavutil.mavlink_connection(
                f"udpout:127.0.0.1:{self.port}", source_system=1, source_component=1
            )
            self.url = f"mavlink:udpin:127.0.0.1:{self.port}"
        self.px4 = autopilot == "px4"
        self.autopilot_id = ML.MAV_AUTOPILOT_PX4 if self.px4 else ML.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.follow_mode = PX4_OFFBOARD if self.px4 else GUIDED
        self.armed = armed
        self.custom_mode = mode if mode is not None else (3 << 16 if self.px4 else 0)
        self.pos = [0.0, 0.0, -altitude]  # NED
        self.vel = [0.0, 0.0, 0.0]
        self.yaw, self.yaw_rate = yaw, 0.0
        self.odometry, self.odometry_after_s = odometry, odometry_after_s
        self.arm_refusals = arm_refusals
        self.first_heartbeat_after_s = first_heartbeat_after_s
        self.received: list[tuple[float, object]] = []  # (monotonic time, pymavlink message)
        self.rates: dict[int, float] = {}  # message id -> Hz, as requested
        self.first_heartbeat_at: float | None = None
        self.silent = False  # True: the radio link is down, nothing is received or sent
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.t0 = time.monotonic()
        self._thread.start()

    # ---- what the tests read ----------------------------------------------------------------
    def messages(self, kind: str) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == kind]

    def commands(self, command: int | None = None) -> list[object]:
        return [m for _, m in self.messages("COMMAND_LONG") if command is None or m.command == command]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    # ---- the vehicle ------------------------------------------------------------------------
    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            c = msg.command
            if c == ML.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.rates[int(msg.param1)] = 1e6 / msg.param2 if msg.param2 > 0 else 0.0
                self._ack(c, ML.MAV_RESULT_ACCEPTED)
            elif c == ML.MAV_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 == 1 and self.arm_refusals != 0:
                    self.arm_refusals -= 1
                    self.conn.mav.statustext_send(ML.MAV_SEVERITY_CRITICAL, b"PreArm: Gyros inconsistent")
                    self._ack(c, ML.MAV_RESULT_FAILED)
                else:
                    self.armed = msg.param1 == 1
                    self._ack(c, ML.MAV_RESULT_ACCEPTED)
            elif c == ML.MAV_CMD_DO_SET_MODE:
                if self.px4:
                    self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
                else:
                    self.custom_mode = int(msg.param2)
                self._ack(c, ML.MAV_RESULT_ACCEPTED)
            elif c == ML.MAV_CMD_NAV_TAKEOFF:
                ok = self.armed and self.custom_mode == GUIDED
                if ok:
                    self.vel = [0.0, 0.0, -0.5]
                    self.takeoff_to = -msg.param7
                self._ack(c, ML.MAV_RESULT_ACCEPTED if ok else ML.MAV_RESULT_FAILED)
            elif c == ML.MAV_CMD_NAV_LAND:
                self.custom_mode = PX4_LAND if self.px4 else LAND
                self.vel = [0.0, 0.0, 0.5]
                self._ack(c, ML.MAV_RESULT_ACCEPTED)
            else:
                self._ack(c, ML.MAV_RESULT_ACCEPTED)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if not (self.armed and self.custom_mode == self.follow_mode):
                return
            if msg.type_mask & 0b111 == 0:  # a position target: go there in one step
                self.vel = [0.0, 0.0, 0.0]
                self.pos = [msg.x, msg.y, msg.z]
                self.yaw_rate = 0.0
                return
            vx, vy, vz = msg.vx, msg.vy, msg.vz
            if msg.coordinate_frame == ML.MAV_FRAME_BODY_OFFSET_NED:
                c, s = math.cos(self.yaw), math.sin(self.yaw)
                vx, vy = c * vx - s * vy, s * vx + c * vy
            self.vel = [vx, vy, vz]
            self.yaw_rate = msg.yaw_rate

    def _step(self, dt: float) -> None:
        if not self.armed:
            self.vel, self.yaw_rate = [0.0, 0.0, 0.0], 0.0
            return
        if self.custom_mode in (LAND, PX4_LAND):  # LAND, by command or by mode: down at 0.5 m/s
            self.vel, self.yaw_rate = [0.0, 0.0, 0.5], 0.0
        for i in range(3):
            self.pos[i] += self.vel[i] * dt
        self.yaw = math.remainder(self.yaw + self.yaw_rate * dt, 2 * math.pi)
        to = getattr(self, "takeoff_to", None)
        if to is not None and self.pos[2] <= to:
            self.pos[2], self.vel, self.takeoff_to = to, [0.0, 0.0, 0.0], None
        if self.pos[2] >= 0.0 and self.vel[2] > 0:  # on the ground
            self.pos[2], self.vel = 0.0, [0.0, 0.0, 0.0]
            if self.custom_mode in (LAND, PX4_LAND):
                self.armed = False

    def _publish(self, msg_id: int, now: float) -> None:
        boot = int((now - self.t0) * 1000)
        mav = self.conn.mav
        if msg_id in (ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, ML.MAVLINK_MSG_ID_ATTITUDE):
            if not self.odometry or now - self.t0 < self.odometry_after_s:
                return
        if msg_id == ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            mav.local_position_ned_send(boot, *self.pos, *self.vel)
        elif msg_id == ML.MAVLINK_MSG_ID_ATTITUDE:
            mav.attitude_send(boot, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yaw_rate)
        elif msg_id == ML.MAVLINK_MSG_ID_SYS_STATUS:
            mav.sys_status_send(0, 0, 0, 500, 12000, -1, 87, 0, 0, 0, 0, 0, 0)
        elif msg_id == ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            air = self.armed and self.pos[2] < -0.05
            mav.extended_sys_state_send(
                0, ML.MAV_LANDED_STATE_IN_AIR if air else ML.MAV_LANDED_STATE_ON_GROUND
            )

    def _run(self) -> None:
        last = time.monotonic()
        due: dict[int, float] = {}
        next_hb = self.t0 + self.first_heartbeat_after_s
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                while (msg := self.conn.recv_match(blocking=False)) is not None:
                    if msg.get_type() == "BAD_DATA" or self.silent:
                        continue
                    with self.lock:
                        self.received.append((now, msg))
                    self._handle(msg)
                self._step(now - last)
                last = now
                if self.silent:
                    next_hb, due = now + 1.0, {}
                elif now >= next_hb:
                    base = ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        ML.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                    )
                    self.conn.mav.heartbeat_send(
                        ML.MAV_TYPE_QUADROTOR, self.autopilot_id, base, self.custom_mode, ML.MAV_STATE_ACTIVE
                    )
                    self.first_heartbeat_at = self.first_heartbeat_at or now
                    next_hb += 1.0
                for msg_id, hz in list(self.rates.items()):
                    if hz > 0 and now >= due.get(msg_id, 0.0) and not self.silent:
                        self._publish(msg_id, now)
                        due[msg_id] = now + 1.0 / hz
            except (OSError, ConnectionError):  # the peer went away (tcp) or is not there yet (udp)
                pass
            self._stop.wait(0.002)
