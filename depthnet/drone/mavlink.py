"""``mavlink:CONNECTION``: a PX4 (OFFBOARD) or ArduPilot (GUIDED) vehicle over pymavlink.

Link. `connect` opens the pymavlink connection (`depthnet.drone.mavlink_modes.parse_mavlink_url`)
and waits for an autopilot's HEARTBEAT (a GCS's is ignored); nothing is sent before it. The
HEARTBEAT's ``autopilot`` field tells ArduPilot from PX4 (their mode tables differ). Then three
threads run until `close`:

- the reader: LOCAL_POSITION_NED and ATTITUDE (odometry), SYS_STATUS (battery), HEARTBEAT
  (armed, mode, link alive), EXTENDED_SYS_STATE (landed state), STATUSTEXT (logged, kept for the
  arming errors) and COMMAND_ACK;
- the streamer: one SET_POSITION_TARGET_LOCAL_NED every 1 / ``setpoint_hz`` s whatever the rate of
  `send` (PX4 leaves OFFBOARD below 2 Hz), a GCS HEARTBEAT at 1 Hz, and
  MAV_CMD_SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED and ATTITUDE at ``telemetry_hz`` (10),
  SYS_STATUS and EXTENDED_SYS_STATE at 2 Hz, asked again every 2 s for a message that has not
  arrived in that time (ArduPilot streams nothing unasked, and sends no LOCAL_POSITION_NED before
  its EKF has an origin).

Setpoints. **Velocity setpoints with yaw rate**, the speed bounded on the ground: every setpoint
goes through `DroneAdapter.clamp` (the norm of the velocity <= ``max_speed``, |yaw rate| <=
``max_yaw_rate``) after the supervisor's bound, so the autopilot's position gains never set the
speed (no position targets far away, no MAV_CMD_DO_CHANGE_SPEED). With odometry (a
LOCAL_POSITION_NED and an ATTITUDE within ``odometry_timeout_s``) ``frame`` is "map": a map-frame
command (ENU) goes out in MAV_FRAME_LOCAL_NED (type mask 0x5C7: velocity and yaw rate) converted
by `depthnet.follow.frames`; the altitude is held on the ground (a vertical velocity
``altitude_gain`` x the error, within the same speed bound) at the altitude the vehicle reported
when odometry first arrived, or the take-off altitude, moved by the commanded vz. A hold is a
position target at the pose where the hold began (mask 0x9F8: position and yaw), a short
distance by construction. Without odometry ``frame`` is "body": the command (FLU) goes out as
velocity in MAV_FRAME_BODY_OFFSET_NED (FRD); a map-frame command then becomes a hold (there is no
yaw to rotate it by) and is counted in ``map_without_odometry``.

Nothing arms the vehicle, changes its mode or takes off unless `takeoff` is called: without
it the pilot switches to OFFBOARD / GUIDED. `takeoff` waits for odometry (the EKF), switches to
GUIDED (ArduPilot) and arms, retrying while the vehicle refuses (its STATUSTEXT reasons logged,
a timeout names them), then MAV_CMD_NAV_TAKEOFF; on PX4 it climbs in OFFBOARD on velocity
setpoints (within ``max_speed``). `land` sends MAV_CMD_NAV_LAND (the LAND mode if refused), stops
streaming and waits until the vehicle disarms; `hover` switches to BRAKE (ArduCopter) or
AUTO.LOITER (PX4) and stops streaming.

No HEARTBEAT for ``link_timeout_s`` is logged as the link lost (`depthnet.drone.base.LinkWatch`,
counted in ``link_losses``), as are its return and every mode change the vehicle reports.
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time
from typing import Any

from depthnet.drone.base import DroneAdapter, DroneError, LinkWatch, register
from depthnet.drone.mavlink_modes import (
    AUTOPILOT_ARDUPILOT,
    AUTOPILOT_PX4,
    FOLLOW_MODE,
    HOVER_MODE,
    LAND_MODE,
    MASK_POSITION_YAW,
    MASK_VELOCITY_YAW_RATE,
    custom_mode,
    mode_name,
    parse_mavlink_url,
    set_mode_params,
)
from depthnet.follow.frames import (
    enu_to_ned,
    flu_to_frd,
    ned_to_enu,
    yaw_ned_to_map,
    yaw_rate_map_to_ned,
)
from depthnet.follow.types import Telemetry, VelocityCommand

# MAVLink numbers used here (common.xml); pymavlink is imported in connect only
MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, MAV_MODE_FLAG_SAFETY_ARMED = 6, 8, 128
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_OFFSET_NED, MAV_RESULT_ACCEPTED = 1, 9, 0
CMD_SET_MESSAGE_INTERVAL, CMD_ARM_DISARM, CMD_DO_SET_MODE = 511, 400, 176
CMD_NAV_TAKEOFF, CMD_NAV_LAND, CMD_DO_CHANGE_SPEED = 22, 21, 178
MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_SYS_STATUS, MSG_EXTENDED_SYS_STATE = 30, 32, 1, 245
LANDED_IN_AIR = (2, 3, 4)  # MAV_LANDED_STATE IN_AIR, TAKEOFF, LANDING


@register("mavlink")
class MavlinkDrone(DroneAdapter):
    """A PX4 / ArduPilot vehicle behind ``mavlink:CONNECTION`` (module docstring).

    ``telemetry_hz``: the rate asked for LOCAL_POSITION_NED and ATTITUDE (>= 10);
    ``link_timeout_s``: no autopilot HEARTBEAT for this long = link lost; ``odometry_timeout_s``:
    odometry older than this = no odometry (the body frame); ``altitude_gain`` (1/s): the ground
    side altitude hold; ``odometry_wait_s``: how long `connect` waits for odometry after the
    heartbeat, so that a vehicle that has it is flown in the map frame from the start.
    """

    def __init__(
        self,
        url: str,
        *,
        telemetry_hz: float = 10.0,
        link_timeout_s: float = 3.0,
        odometry_timeout_s: float = 1.0,
        altitude_gain: float = 1.0,
        odometry_wait_s: float = 1.5,
        **options: Any,
    ) -> None:
        super().__init__(url, **options)
        self.device, self.baud = parse_mavlink_url(url)
        self.telemetry_hz = float(telemetry_hz)
        self.link_timeout_s, self.odometry_timeout_s = float(link_timeout_s), float(odometry_timeout_s)
        self.altitude_gain = float(altitude_gain)
        self.odometry_wait_s = float(odometry_wait_s)
        self.master = None
        self.autopilot = "unknown"
        self.target = (1, 1)
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._streaming = False
        self._t0 = time.monotonic()
        # telemetry (guarded by _cond)
        self._msgs: dict[str, tuple[float, Any]] = {}
        self._acks: dict[int, tuple[float, int]] = {}
        self._texts: collections.deque[tuple[float, str]] = collections.deque(maxlen=50)
        self._armed = False
        self._mode = None
        self.link = LinkWatch(url, self.link_timeout_s, "HEARTBEAT", self.log)
        self._alt_ref: float | None = None  # NED z the altitude hold holds
        self._hold_pose: tuple[float, float, float, float] | None = None  # NED x, y, z, yaw
        # stats
        self.setpoints_sent = self.heartbeats_sent = self.map_without_odometry = 0
        self.interval_requests = 0
        self._last_sp: float | None = None  # None after a pause: gaps count while streaming only
        self._stream_span = 0.0
        self._stream_pairs = 0
        self.largest_gap_s = 0.0
        self.max_speed_reported = 0.0  # armed, outside an adapter-run take-off
        self.takeoff_max_speed = 0.0
        self._in_takeoff = False
        #: seconds: ekf_wait_s (takeoff to odometry), arm_s (first arming request to armed),
        #: climb_s (armed to 90 % of the take-off altitude), land_to_disarm_s
        self.timings: dict[str, float] = {}

    # ---- link -----------------------------------------------------------------------------
    def connect(self, timeout_s: float = 5.0) -> None:
        from pymavlink import mavutil

        deadline = time.monotonic() + timeout_s
        try:
            kw = {"source_system": 255, "source_component": 190}
            if self.device.startswith("tcp:"):
                kw.update(retries=max(0, int(timeout_s) - 1), reconnect_delay=1)
            if self.baud:
                kw["baud"] = self.baud
            self.master = mavutil.mavlink_connection(self.device, **kw)
        except Exception as e:  # refused, no such port, bad address: pymavlink raises various types
            raise DroneError(f"{self.url}: cannot open the MAVLink connection: {e}") from e
        hb = None
        while hb is None and time.monotonic() < deadline:
            try:
                msg = self.master.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            except (OSError, ConnectionError) as e:
                self.close()
                raise DroneError(f"{self.url}: the MAVLink link failed: {e}") from e
            if msg is not None and msg.type != MAV_TYPE_GCS and msg.autopilot != MAV_AUTOPILOT_INVALID:
                hb = msg
        if hb is None:
            self.close()
            raise DroneError(
                f"{self.url}: no autopilot HEARTBEAT within {timeout_s:g} s (vehicle silent or unreachable)"
            )
        self.target = (hb.get_srcSystem(), hb.get_srcComponent())
        self.autopilot = {AUTOPILOT_ARDUPILOT: "ardupilot", AUTOPILOT_PX4: "px4"}.get(hb.autopilot, "generic")
        self._on_heartbeat(time.monotonic(), hb)
        self.log(
            f"{self.url}: link up, system {self.target[0]} component {self.target[1]}, "
            f"autopilot {self.autopilot}, mode {self._mode}, {'armed' if self._armed else 'disarmed'}"
        )
        self._t0 = time.monotonic()
        self._streaming = True
        for name, target in (("reader", self._read), ("streamer", self._stream)):
            t = threading.Thread(target=target, name=f"mavlink {name} {self.url}", daemon=True)
            t.start()
            self._threads.append(t)
        # a vehicle with a position estimate is flown in the map frame from the first frame: the
        # caller decides the frame when connect returns (a vehicle without one, e.g. an EKF
        # still waiting for its origin, costs this short wait and is flown in the body frame)
        wait = min(self.odometry_wait_s, max(0.0, deadline - time.monotonic()))
        if self._wait(lambda: self._odometry(time.monotonic()) is not None, wait):
            self.log(f"{self.url}: odometry (LOCAL_POSITION_NED, ATTITUDE): the map frame")
        else:
            self.log(f"{self.url}: no odometry within {wait:.1f} s: the body frame until it comes")

    def close(self) -> None:
        self._stop.set()
        self._streaming = False
        connected = bool(self._threads)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(2.0)
        self._threads = []
        if connected:  # the run's record of the link: rates, gaps, speeds, timings
            self.log(f"{self.url}: closed; stats {json.dumps(self.stats())}")
        if self.master is not None:
            try:
                self.master.close()
            except OSError:
                pass
            self.master = None

    def _mav(self, send) -> None:
        """Send through pymavlink's encoder (``send(mav)``), one thread at a time."""
        if self.master is None:
            return
        with self._send_lock:
            try:
                send(self.master.mav)
            except OSError as e:  # a transient network error: the link check reports an outage
                self.log(f"{self.url}: send failed: {e}")

    def command_long(self, command: int, *params: float, wait_s: float = 0.0) -> int | None:
        """Send COMMAND_LONG ``command`` (params padded to 7); with ``wait_s`` the MAV_RESULT of its
        COMMAND_ACK (None: no ack in time)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        sent = time.monotonic()
        self._mav(lambda mav: mav.command_long_send(self.target[0], self.target[1], command, 0, *p))
        if wait_s <= 0:
            return None
        with self._cond:
            ok = self._cond.wait_for(lambda: self._acks.get(command, (0.0, 0))[0] >= sent, wait_s)
            return self._acks[command][1] if ok else None

    def _request_intervals(self, now: float, only_missing: bool) -> None:
        rates = {
            MSG_LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", self.telemetry_hz),
            MSG_ATTITUDE: ("ATTITUDE", self.telemetry_hz),
            MSG_SYS_STATUS: ("SYS_STATUS", 2.0),
            MSG_EXTENDED_SYS_STATE: ("EXTENDED_SYS_STATE", 2.0),
        }
        for msg_id, (name, hz) in rates.items():
            with self._cond:
                seen = self._msgs.get(name, (-1e9, None))[0]
            if only_missing and now - seen < 2.0:
                continue
            self.interval_requests += 1
            self.command_long(CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    # ---- threads ----------------------------------------------------------------------------
    def _read(self) -> None:
        while not self._stop.is_set() and self.master is not None:
            try:
                msg = self.master.recv_match(blocking=True, timeout=0.1)
            except (OSError, ConnectionError, AttributeError):  # closed under us
                if self._stop.wait(0.1):
                    return
                continue
            if msg is None or msg.get_srcSystem() != self.target[0]:
                continue
            now, kind = time.monotonic(), msg.get_type()
            if kind == "HEARTBEAT":
                if msg.get_srcComponent() == self.target[1]:
                    self._on_heartbeat(now, msg)
                continue
            with self._cond:
                self._msgs[kind] = (now, msg)
                if kind == "LOCAL_POSITION_NED":
                    speed = math.sqrt(msg.vx**2 + msg.vy**2 + msg.vz**2)
                    if self._in_takeoff:
                        self.takeoff_max_speed = max(self.takeoff_max_speed, speed)
                    elif self._armed:
                        self.max_speed_reported = max(self.max_speed_reported, speed)
                    if self._alt_ref is None:
                        self._alt_ref = float(msg.z)
                elif kind == "COMMAND_ACK":
                    self._acks[int(msg.command)] = (now, int(msg.result))
                elif kind == "STATUSTEXT":
                    self._texts.append((now, str(msg.text).rstrip("\x00")))
                self._cond.notify_all()
            if kind == "STATUSTEXT":
                self.log(f"{self.url}: vehicle says: {self._texts[-1][1]}")

    def _on_heartbeat(self, now: float, hb) -> None:
        with self._cond:
            self._msgs["HEARTBEAT"] = (now, hb)
            self._armed = bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            old, self._mode = self._mode, mode_name(self.autopilot, hb.custom_mode)
            new = self._mode
            self._cond.notify_all()
        if old is not None and old != new:
            self.log(f"{self.url}: the vehicle's mode {old} -> {new}")

    def _stream(self) -> None:
        from pymavlink import mavutil

        period = 1.0 / self.setpoint_hz
        next_sp = next_hb = time.monotonic()
        next_req = next_sp + 2.0
        self._request_intervals(next_sp, only_missing=False)
        while not self._stop.is_set():
            now = time.monotonic()
            if self._streaming and now >= next_sp:
                self._send_setpoint(now)
                # on the fixed grid; after a stall (a pause, a slow machine) from now, never a burst
                next_sp = next_sp + period if next_sp + period > now else now + period
            if now >= next_hb:
                self._mav(
                    lambda mav: mav.heartbeat_send(
                        MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, mavutil.mavlink.MAV_STATE_ACTIVE
                    )
                )
                self.heartbeats_sent += 1
                next_hb += 1.0
            if now >= next_req:
                self._request_intervals(now, only_missing=True)
                next_req = now + 2.0
            with self._cond:
                self.link.update(now, self._msgs.get("HEARTBEAT", (None,))[0])
            wake = min(next_hb, next_req, next_sp if self._streaming else now + period)
            self._stop.wait(max(0.0, wake - time.monotonic()))

    def _pause_streaming(self) -> None:
        self._streaming = False

    def _resume_streaming(self) -> None:
        self._last_sp = None
        self._streaming = True

    def _odometry(self, now: float):
        """(LOCAL_POSITION_NED, ATTITUDE) when both are fresh, else None."""
        with self._cond:
            lp, att = self._msgs.get("LOCAL_POSITION_NED"), self._msgs.get("ATTITUDE")
        if lp is None or att is None:
            return None
        if now - lp[0] > self.odometry_timeout_s or now - att[0] > self.odometry_timeout_s:
            return None
        return lp[1], att[1]

    def setpoint(self, cmd: VelocityCommand, now: float) -> tuple[int, int, tuple[float, ...]]:
        """(MAV_FRAME, type mask, (x, y, z, vx, vy, vz, yaw, yaw_rate)) of the setpoint for ``cmd``
        now (module docstring): the one place where commands become MAVLink setpoints."""
        odo = self._odometry(now)
        if cmd.hold or (cmd.frame == "map" and odo is None):
            if not cmd.hold:
                self.map_without_odometry += 1
            if odo is None:
                return MAV_FRAME_BODY_OFFSET_NED, MASK_VELOCITY_YAW_RATE, (0.0,) * 8
            lp, att = odo
            if self._hold_pose is None:
                self._hold_pose = (lp.x, lp.y, lp.z if self._alt_ref is None else self._alt_ref, att.yaw)
            x, y, z, yaw = self._hold_pose
            return MAV_FRAME_LOCAL_NED, MASK_POSITION_YAW, (x, y, z, 0.0, 0.0, 0.0, yaw, 0.0)
        if self._hold_pose is not None:  # leaving a hold: hold the altitude it held
            self._alt_ref, self._hold_pose = self._hold_pose[2], None
        cmd = self.clamp(cmd)
        if cmd.frame == "body":
            vx, vy, vz = flu_to_frd(cmd.vx, cmd.vy, cmd.vz)
            rate = yaw_rate_map_to_ned(cmd.yaw_rate)  # CCW about up = -(CW about down), as in FRD
            return MAV_FRAME_BODY_OFFSET_NED, MASK_VELOCITY_YAW_RATE, (0, 0, 0, vx, vy, vz, 0, rate)
        lp, _ = odo
        vn, ve, vd = enu_to_ned(cmd.vx, cmd.vy, cmd.vz)
        if self._alt_ref is None or cmd.vz != 0.0:  # a commanded climb / descent moves the hold
            self._alt_ref = float(lp.z)
        else:
            err = self._alt_ref - lp.z
            vd += max(-self.max_speed, min(self.max_speed, self.altitude_gain * err))
        c = self.clamp(VelocityCommand(vn, ve, vd, cmd.yaw_rate))
        return (
            MAV_FRAME_LOCAL_NED,
            MASK_VELOCITY_YAW_RATE,
            (0, 0, 0, c.vx, c.vy, c.vz, 0, yaw_rate_map_to_ned(c.yaw_rate)),
        )

    def _send_setpoint(self, now: float) -> None:
        cmd = self.streamed(now)
        frame, mask, (x, y, z, vx, vy, vz, yaw, rate) = self.setpoint(cmd, now)
        boot_ms = int((now - self._t0) * 1000) & 0xFFFFFFFF
        self._mav(
            lambda mav: mav.set_position_target_local_ned_send(
                boot_ms, self.target[0], self.target[1], frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, rate
            )
        )
        if self._last_sp is not None:
            self.largest_gap_s = max(self.largest_gap_s, now - self._last_sp)
            self._stream_span += now - self._last_sp
            self._stream_pairs += 1
        self._last_sp = now
        self.setpoints_sent += 1

    # ---- the adapter interface --------------------------------------------------------------
    @property
    def frame(self) -> str:  # type: ignore[override]
        return "map" if self._odometry(time.monotonic()) is not None else "body"

    def send(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> None:
        self.accept(cmd)

    def _wait(self, pred, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(pred, timeout_s)

    def _reasons(self, since: float) -> list[str]:
        with self._cond:
            return list(dict.fromkeys(t for at, t in self._texts if at >= since))

    def set_mode(self, name: str, timeout_s: float = 3.0) -> None:
        """Switch to mode ``name`` and wait for the HEARTBEAT to show it (DroneError otherwise)."""
        want = custom_mode(self.autopilot, name)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.command_long(CMD_DO_SET_MODE, *set_mode_params(self.autopilot, name))
            if self._wait(lambda: self._msgs["HEARTBEAT"][1].custom_mode == want, 1.0):
                self.log(f"{self.url}: mode {name}")
                return
        raise DroneError(
            f"{self.url}: the vehicle did not switch to {name} within {timeout_s:g} s (mode {self._mode})"
        )

    def _require_modes(self, what: str) -> None:
        if self.master is None:
            raise DroneError(f"{self.url}: not connected")
        if self.autopilot not in FOLLOW_MODE:
            raise DroneError(f"{self.url}: {what} needs PX4 or ArduPilot, the vehicle is {self.autopilot}")

    def arm(self, timeout_s: float) -> float:
        """Arm, retrying every 2 s while the vehicle refuses; the seconds it took. DroneError naming
        the vehicle's reasons (its STATUSTEXT) after ``timeout_s``."""
        start = time.monotonic()
        deadline, tries = start + timeout_s, 0
        while time.monotonic() < deadline:
            tries += 1
            result = self.command_long(CMD_ARM_DISARM, 1.0, wait_s=2.0)
            if self._wait(lambda: self._armed, 1.0 if result == MAV_RESULT_ACCEPTED else 0.05):
                took = time.monotonic() - start
                self.timings["arm_s"] = took
                self.log(f"{self.url}: armed after {took:.1f} s ({tries} tries)")
                return took
            reasons = self._reasons(start)
            self.log(
                f"{self.url}: arming refused (result {result}): {'; '.join(reasons[-3:]) or 'no reason given'}"
            )
            self._stop.wait(1.0)
        reasons = [r for r in self._reasons(start) if "arm" in r.lower()] or self._reasons(start)
        raise DroneError(
            f"{self.url}: not armed within {timeout_s:g} s ({tries} tries); the vehicle said: "
            + ("; ".join(reasons[-6:]) or "nothing")
        )

    def takeoff(self, altitude_m: float, timeout_s: float = 120.0) -> None:
        """Wait for odometry, switch to the follow mode, arm and climb to ``altitude_m`` (module
        docstring), all within ``timeout_s`` (ArduCopter with GPS: its EKF takes about 40 s after
        boot, its arming checks up to 20 s more); DroneError naming the step that timed out."""
        self._require_modes("--takeoff")
        self._in_takeoff = True
        try:
            self._takeoff(altitude_m, timeout_s)
        finally:
            self._in_takeoff = False

    def _takeoff(self, altitude_m: float, timeout_s: float) -> None:
        start = time.monotonic()
        deadline = start + timeout_s
        self.log(f"{self.url}: waiting for LOCAL_POSITION_NED (the EKF's origin / position estimate)")
        if not self._wait(lambda: self._odometry(time.monotonic()) is not None, timeout_s):
            raise DroneError(
                f"{self.url}: no LOCAL_POSITION_NED within {timeout_s:g} s: the vehicle has no position "
                "estimate (ArduPilot indoors needs SET_GPS_GLOBAL_ORIGIN, PX4 flow / VIO / mocap)"
            )
        self.timings["ekf_wait_s"] = time.monotonic() - start
        ground = self._odometry(time.monotonic())[0].z
        target = ground - float(altitude_m)
        self.own(VelocityCommand(frame="map"))  # zero velocity, not a position hold
        self._hold_pose = None
        if self.autopilot == "ardupilot":
            self.set_mode(FOLLOW_MODE["ardupilot"])
            self.arm(deadline - time.monotonic())
            self._alt_ref = target
            # no setpoints during ArduCopter's take-off: a velocity target would end it (and on
            # the ground keep it there). Its lift-off is its own: in SITL it peaks at about
            # 1.2 m/s in the first 0.5 m whatever WPNAV_SPEED_UP or MAV_CMD_DO_CHANGE_SPEED
            # say (docs/flying.md), reported apart as takeoff_max_speed_m_s
            self._pause_streaming()
            try:
                if (
                    self.command_long(CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, float(altitude_m), wait_s=3.0)
                    != 0
                ):
                    raise DroneError(
                        f"{self.url}: MAV_CMD_NAV_TAKEOFF {altitude_m:g} m refused: {self._reasons(start)[-3:]}"
                    )
                self._wait(
                    lambda: self._msgs["LOCAL_POSITION_NED"][1].z <= ground - 0.9 * altitude_m,
                    max(0.0, deadline - time.monotonic()),
                )
            finally:
                self._resume_streaming()
        else:  # PX4: offboard setpoints are already streaming; climb on the altitude hold
            self._alt_ref = target
            self.arm(deadline - time.monotonic())
            self.set_mode(FOLLOW_MODE["px4"])
        ok = self._wait(
            lambda: self._msgs["LOCAL_POSITION_NED"][1].z <= ground - 0.9 * altitude_m,
            max(0.0, deadline - time.monotonic()),
        )
        self._resume_streaming()
        if not ok:
            raise DroneError(f"{self.url}: take-off to {altitude_m:g} m not reached within {timeout_s:g} s")
        self.timings["climb_s"] = (
            time.monotonic() - start - self.timings["ekf_wait_s"] - self.timings["arm_s"]
        )
        self.log(
            f"{self.url}: at {ground - self._msgs['LOCAL_POSITION_NED'][1].z:.2f} m, took {time.monotonic() - start:.1f} s"
        )
        self.own(VelocityCommand(frame="map"))

    def land(self, timeout_s: float = 30.0) -> None:
        """MAV_CMD_NAV_LAND (or the LAND mode), stop streaming, wait until disarmed. A disarmed
        vehicle is left alone (landing it would change its mode)."""
        if self.master is None:
            return
        if not self._armed:
            self._streaming = False
            self.log(f"{self.url}: disarmed: nothing to land")
            return
        start = time.monotonic()
        result = self.command_long(CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0, wait_s=2.0)
        if result != MAV_RESULT_ACCEPTED and self.autopilot in LAND_MODE:
            self.set_mode(LAND_MODE[self.autopilot])
        self._streaming = False
        self.log(f"{self.url}: landing")
        if not self._wait(lambda: not self._armed, timeout_s):
            raise DroneError(
                f"{self.url}: still armed {timeout_s:g} s after the land command (mode {self._mode})"
            )
        self.timings["land_to_disarm_s"] = time.monotonic() - start
        self.log(
            f"{self.url}: landed and disarmed {self.timings['land_to_disarm_s']:.1f} s after the land command"
        )

    def hover(self) -> None:
        """Switch to the vehicle's hold mode (BRAKE / AUTO.LOITER) and stop streaming."""
        self._require_modes("--on-exit hover")
        if not self._armed:
            self._streaming = False
            return
        self.set_mode(HOVER_MODE[self.autopilot])
        self._streaming = False

    def telemetry(self) -> Telemetry:
        now = time.monotonic()
        with self._cond:
            msgs = dict(self._msgs)
            armed, mode = self._armed, self._mode
        hb = msgs.get("HEARTBEAT")
        odo = self._odometry(now)
        pose = velocity = None
        if odo is not None:
            lp, att = odo
            pose = (*ned_to_enu(lp.x, lp.y, lp.z), yaw_ned_to_map(att.yaw))
            velocity = ned_to_enu(lp.vx, lp.vy, lp.vz)
        sys = msgs.get("SYS_STATUS")
        battery = None if sys is None or sys[1].battery_remaining < 0 else float(sys[1].battery_remaining)
        ext = msgs.get("EXTENDED_SYS_STATE")
        return Telemetry(
            t=hb[0] if hb else now,
            link_alive=hb is not None and now - hb[0] <= self.link_timeout_s,
            pose=pose,
            velocity=velocity,
            battery=battery,
            armed=armed if hb else None,
            in_air=None if ext is None else ext[1].landed_state in LANDED_IN_AIR,
            mode=mode,
        )

    def stats(self) -> dict[str, Any]:
        span = self._stream_span
        return {
            "setpoints_sent": self.setpoints_sent,
            "stale_holds": self.stale_holds,
            "setpoint_rate_hz": self._stream_pairs / span if span > 0 else 0.0,
            "largest_gap_s": self.largest_gap_s,
            "max_speed_reported_m_s": self.max_speed_reported,
            "takeoff_max_speed_m_s": self.takeoff_max_speed,
            **{k: v for k, v in self.timings.items() if not k.startswith("_")},
            "heartbeats_sent": self.heartbeats_sent,
            "link_losses": self.link.losses,
            "map_without_odometry": self.map_without_odometry,
            "autopilot": self.autopilot,
        }


__all__ = ["MavlinkDrone"]
