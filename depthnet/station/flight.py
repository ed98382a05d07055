"""The ground station's flight: the safety supervisor between the controller and a drone adapter.

`Flight` owns one `depthnet.drone.base.DroneAdapter` (``--drone URL``) and one
`depthnet.follow.safety.Supervisor`. `start` connects (and takes off with ``--takeoff``) and
starts the sender thread; per frame (`on_frame`, from `depthnet.station.live`) the controller's
command, the pose of the adapter's telemetry (map frame when it has one: odometry, else the body
frame) and the obstacles of the frame's depth map go through `Supervisor.supervise`; the sender
thread calls `Supervisor.velocity` at ``--setpoint-hz`` with the latest pose and sends the result,
holds or lands (a stalled video: hold after ``--frame-timeout-s``, land after ``--link-land-s``).
A setpoint that fails (an exception in the supervisor, the telemetry or the adapter) holds the
vehicle, and failing for ``--link-land-s`` lands it; the failures are counted
(``setpoint_failures``) and logged once a second. Should the sender thread stall or die, the
streaming adapters hold by themselves after ``command_timeout_s`` (`depthnet.drone.base`).

`finish` runs the on-exit action (``--on-exit land|hover``) whatever ended the run: the source's
end, Ctrl-C, SIGTERM (the command line turns it into KeyboardInterrupt) or an exception in the
loop; it is idempotent. Its counters (`stats`) go into the summary: ``interventions``, ``landed``,
``setpoints_sent``, ``setpoint_failures``, ``max_speed_m_s`` (the fastest the drone moved: the
telemetry's velocity, else the fastest setpoint sent) and ``adapter`` (the adapter's own `stats`: for MAVLink the setpoint rate
and largest gap on the wire, the vehicle's reported speeds and the link / arm / take-off timings).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

from depthnet.drone.base import DroneAdapter
from depthnet.follow.controller import Command
from depthnet.follow.obstacles import half_fov, obstacle_points, to_map
from depthnet.follow.safety import HOLD_ACTION, LAND, SafetyConfig, Supervisor

log = logging.getLogger(__name__)

ON_EXIT = ("land", "hover")


class Flight:
    """The supervised link to one drone (module docstring)."""

    def __init__(
        self,
        adapter: DroneAdapter,
        safety: SafetyConfig,
        *,
        on_exit: str = "land",
        takeoff_alt: float | None = None,
    ) -> None:
        if on_exit not in ON_EXIT:
            raise ValueError(f"--on-exit: must be one of {', '.join(ON_EXIT)}, got {on_exit!r}")
        self.adapter, self.safety = adapter, safety
        self.on_exit, self.takeoff_alt = on_exit, takeoff_alt
        self.frame = "body"
        self.supervisor: Supervisor | None = None
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread: threading.Thread | None = None
        self.landed = self.landing = False
        self.land_lock = threading.Lock()
        self.exit_action: str | None = None
        self.max_speed = 0.0
        self.finished = False
        self.command: dict[str, Any] | None = None
        self.failures = 0  # setpoint ticks that raised
        self.failing_since: float | None = None
        self.failures_logged_at: float | None = None

    # ----------------------------------------------------------------- start
    def connect(self, timeout_s: float = 5.0) -> str:
        """Connect the adapter; returns the controller's frame: "map" when its telemetry has a pose."""
        self.adapter.connect(timeout_s)
        self._choose_frame()
        return self.frame

    def _choose_frame(self) -> None:
        self.frame = "map" if self.adapter.telemetry().pose is not None else "body"
        self.supervisor = Supervisor(self.safety, frame=self.frame, on_event=self._event)

    def start(self) -> None:
        """Take off (when asked) and start streaming setpoints. A vehicle whose odometry came up
        during the take-off (an EKF that had no origin at connect) is flown in the map frame."""
        if self.supervisor is None:
            self.connect()
        if self.takeoff_alt is not None:
            self.adapter.takeoff(self.takeoff_alt)
            if self.frame == "body" and self.adapter.telemetry().pose is not None:
                self._choose_frame()  # nothing supervised yet: the supervisor starts in the map frame
                log.info("[ground-station] odometry after take-off: the controller runs in the map frame")
        self.thread = threading.Thread(target=self._loop, name="gs-setpoints", daemon=True)
        self.thread.start()

    def _event(self, t: float, reason: str, text: str) -> None:
        log.info("[ground-station] safety: %s (%s)", reason, text)

    # ----------------------------------------------------------------- per frame
    def pose(self) -> tuple[float, float, float] | None:
        """(x, y, yaw) of the adapter's telemetry in the map frame, or None (body frame)."""
        if self.frame != "map":
            return None
        p = self.adapter.telemetry().pose
        return None if p is None else (float(p[0]), float(p[1]), float(p[3]))

    def full_pose(self) -> tuple[float, float, float, float] | None:
        """(x, y, z, yaw) of the adapter's telemetry (map frame), or None when it reports none."""
        p = self.adapter.telemetry().pose
        return None if p is None else (float(p[0]), float(p[1]), float(p[2]), float(p[3]))

    def on_frame(self, command: Command, pose, depth, focal: float, pitch_down_deg: float) -> dict[str, Any]:
        """Supervise one frame's command; returns the line's ``safety`` field (the supervised
        setpoint, its action and reasons, and the vehicle's state: `vehicle`)."""
        points = None
        if depth is not None:
            points = obstacle_points(
                depth,
                focal,
                pitch_down_deg=pitch_down_deg,
                exclude=[command.box] if command.box is not None else [],
                band=self.safety.obstacle_band,
            )
            if self.frame == "map" and pose is not None:
                points = to_map(points, pose)
        fov = half_fov(depth.shape[1], focal) if depth is not None else None
        with self.lock:
            sp = self.supervisor.supervise(time.monotonic(), command, pose, points, fov)
        return {
            "action": sp.action,
            "frame": sp.frame,
            "x": round(sp.p[0], 4),
            "y": round(sp.p[1], 4),
            "psi": round(sp.psi, 5),
            "interventions": list(sp.reasons),
            "drone": self.vehicle(),
        }

    def vehicle(self) -> dict[str, Any]:
        """The vehicle's state as its telemetry reports it, for the line's ``safety`` (and so the
        live view's and the record's ``/safety``): ``link_alive``, ``mode``, ``armed``,
        ``battery`` (percent) and ``odometry`` (whether it reports a pose); None where unknown.
        A telemetry that fails here is named in ``error`` (the sender thread acts on it)."""
        try:
            tel = self.adapter.telemetry()
        except Exception as e:
            return {"error": f"{type(e).__name__}: {e}"}
        battery = None if tel.battery is None else round(float(tel.battery), 1)
        return {
            "link_alive": bool(tel.link_alive),
            "mode": tel.mode,
            "armed": tel.armed,
            "battery": battery,
            "odometry": tel.pose is not None,
        }

    def publish(self, command: dict[str, Any]) -> None:
        """The frame's command as the JSON line shows it (``frame``: its index), handed to the
        adapter with every setpoint until the next frame's (the udp adapter sends it along)."""
        with self.lock:
            self.command = command

    # ----------------------------------------------------------------- setpoint rate
    def _loop(self) -> None:
        period = 1.0 / self.adapter.setpoint_hz
        while not self.stop.is_set():
            t0 = time.monotonic()
            try:
                self.tick()
                self._recovered(t0)
            except Exception as e:  # a failed setpoint never kills the thread: hold, then land
                self._failed(t0, e)
            if self.landed:
                return
            self.stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def _failed(self, now: float, error: Exception) -> None:
        """A setpoint failed: the adapter holds (it would otherwise stream the last velocity);
        failing for ``link_land_s`` lands. Logged at the first failure, then once a second."""
        self.failures += 1
        if self.failing_since is None:
            self.failing_since = now
        failing = now - self.failing_since
        action = "land" if failing >= self.safety.link_land_s else "hold"
        say = action == "land" or self.failures_logged_at is None or now - self.failures_logged_at >= 1.0
        if say:
            self.failures_logged_at = now
            log.error(
                "[ground-station] setpoint failed (%d in all, failing for %.1f s): %s: %s",
                self.failures,
                failing,
                error,
                "landing" if action == "land" else f"holding; landing after {self.safety.link_land_s:g} s",
            )
        try:
            if action == "land":
                self._land()
            else:
                self.adapter.hold()
        except Exception as e:  # the adapter itself is broken: finish() lands or closes it
            if say:
                log.error("[ground-station] the adapter's %s failed too: %s", action, e)

    def _recovered(self, now: float) -> None:
        if self.failing_since is not None:
            log.info("[ground-station] setpoints again after %.1f s of failures", now - self.failing_since)
        self.failing_since = self.failures_logged_at = None

    def tick(self) -> None:
        """One setpoint: the supervisor's velocity from the latest pose, sent, held or landed."""
        pose = self.pose()
        with self.lock:
            tick = self.supervisor.velocity(time.monotonic(), pose)
            command = self.command
        if tick.action == LAND:
            self._land()
        elif tick.action == HOLD_ACTION:
            self.adapter.hold()
        else:
            self.adapter.send(tick.command, command)
        vel = self.adapter.telemetry().velocity
        speed = math.hypot(vel[0], vel[1]) if vel is not None else tick.command.speed
        self.max_speed = max(self.max_speed, speed)

    def _land(self) -> None:
        """Land once, from the sender thread or `finish`, whichever comes first."""
        with self.land_lock:
            if self.landed or self.landing:
                return
            self.landing = True
        try:
            self.adapter.land()
        except BaseException:
            self.landing = False  # finish() tries again
            raise
        self.landed = True
        self.exit_action = self.exit_action or "land"

    # ----------------------------------------------------------------- end
    def finish(self, reason: str = "") -> None:
        """Stop streaming, run the on-exit action, close the adapter (idempotent)."""
        if self.finished:
            return
        self.finished = True
        self.stop.set()
        try:  # a second Ctrl-C while waiting here still closes the adapter
            if self.thread is not None:
                self.thread.join(5.0)
                if self.landing:  # the sender thread is landing (the supervisor's or failing setpoints)
                    self.thread.join(60.0)
            if not self.landed:
                if self.on_exit == "land":
                    self._land()
                else:
                    self.adapter.hover()
                    self.exit_action = "hover"
                log.info("[ground-station] on exit (%s): %s", reason or "end", self.exit_action)
        finally:
            self.adapter.close()

    def stats(self) -> dict[str, Any]:
        sup = self.supervisor
        sent = self.adapter.stats().get("setpoints_sent", 0)
        return {
            "drone": self.adapter.url,
            "control_frame": self.frame,
            "interventions": sup.counts() if sup is not None else {},
            "landed": bool(self.landed),
            "exit_action": self.exit_action,
            "setpoints_sent": int(sent),
            "setpoint_failures": self.failures,
            "max_speed_m_s": round(self.max_speed, 4),
            "adapter": _jsonable(self.adapter.stats()),
        }


def _jsonable(stats: dict[str, Any]) -> dict[str, Any]:
    """The adapter's own counters (setpoint rate, largest gap, timings) for the summary: numbers
    rounded, anything else that JSON cannot hold as text."""
    out: dict[str, Any] = {}
    for k, v in stats.items():
        if isinstance(v, bool) or v is None or isinstance(v, str | int):
            out[k] = v
        elif isinstance(v, float):
            out[k] = round(v, 4) if math.isfinite(v) else None
        else:
            out[k] = str(v)
    return out
