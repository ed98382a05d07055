"""The drone adapter interface, the registry of adapters by URL scheme, and the ``none`` adapter.

An adapter owns the link to one vehicle. The ground station (and the simulator) call, in order:

1. ``connect(timeout_s)``: wait for the link (heartbeat, state packets); `DroneError` naming the
   URL when the vehicle is unreachable or silent. Nothing is sent to the vehicle that changes its
   state before this returns, and nothing arms it, changes its mode or takes off unless
   ``takeoff`` is called.
2. ``takeoff(altitude_m, timeout_s)`` only when the user asked for it (``--takeoff``).
3. ``send(cmd, command)`` for every supervised velocity setpoint (`depthnet.follow.types.
   VelocityCommand`: m/s and rad/s in the map frame, ENU, or the body frame, FLU); the adapter
   streams the latest one at its own rate (``setpoint_hz``) whatever the inference rate, and a
   hold instead once no ``send`` came for ``command_timeout_s`` (`streamed`: the ground station's
   sender stalled or died; the vehicle is not left flying its last velocity). ``command``
   is the controller's command as JSON (`depthnet.follow.controller.Command.to_json`), for adapters
   that forward it (``udp://``).
4. ``hold()``: zero velocity, hold position (a stalled video, the supervisor's hold).
5. ``land()`` or ``hover()`` on exit (``--on-exit``), then ``close()``.

``telemetry()`` returns the latest `depthnet.follow.types.Telemetry`; ``stats()`` the counters
that go into the run's summary (``setpoints_sent``, ...).

Every adapter takes the options ``setpoint_hz``, ``max_speed`` (m/s), ``max_yaw_rate`` (rad/s),
``command_timeout_s`` (default: five setpoint periods, at least 0.5 s) and ``log`` (a callable
taking one line); ``frame`` says which frame it flies now ("map" once the
vehicle reports odometry). `clamp_command` is the adapters' last guard after the supervisor's.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

from depthnet.follow.types import HOLD, Telemetry, VelocityCommand


class DroneError(RuntimeError):
    """A drone link failed or refused a request; the message names the URL."""


#: the adapters' last-guard bounds when the caller gives none (the supervisor's defaults)
DEFAULT_MAX_SPEED = 0.5
DEFAULT_MAX_YAW_RATE = math.radians(45.0)


def clamp_command(cmd: VelocityCommand, max_speed: float, max_yaw_rate: float) -> VelocityCommand:
    """``cmd`` with its speed (the norm of vx, vy, vz) scaled down to ``max_speed`` and its yaw rate
    clipped to +-``max_yaw_rate``; the direction is kept. A non-finite component becomes 0."""

    def fin(v: float) -> float:
        return float(v) if math.isfinite(v) else 0.0

    vx, vy, vz, wz = fin(cmd.vx), fin(cmd.vy), fin(cmd.vz), fin(cmd.yaw_rate)
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed > max_speed:
        k = max_speed / speed
        vx, vy, vz = vx * k, vy * k, vz * k
    wz = max(-max_yaw_rate, min(max_yaw_rate, wz))
    return VelocityCommand(vx, vy, vz, wz, cmd.frame, cmd.hold)


class LinkWatch:
    """Logs a link going down (nothing heard for ``timeout_s``) and coming back, with how long
    nothing was heard, and counts the losses (``losses``). Safe to call from several threads."""

    def __init__(self, url: str, timeout_s: float, what: str, log: Callable[[str], None]) -> None:
        self.url, self.timeout_s, self.what, self.log = url, float(timeout_s), what, log
        self.silent_since: float | None = None  # link lost: when it was last heard (None: up)
        self.losses = 0
        self._lock = threading.Lock()

    def update(self, now: float, heard_at: float | None) -> bool:
        """Whether the link is up at ``now``, the last message heard at ``heard_at`` (None: none)."""
        alive = heard_at is not None and now - heard_at <= self.timeout_s
        with self._lock:
            went = not alive and self.silent_since is None and heard_at is not None
            back = alive and self.silent_since is not None
            gone = heard_at - self.silent_since if back else 0.0
            if went:
                self.silent_since, self.losses = heard_at, self.losses + 1
            elif back:
                self.silent_since = None
        if went:
            self.log(
                f"{self.url}: link lost: no {self.what} for {self.timeout_s:g} s; nothing sent "
                "arrives, the vehicle's own failsafes act"
            )
        elif back:
            self.log(f"{self.url}: link back after {gone:.1f} s without a {self.what}")
        return alive


class DroneAdapter(ABC):
    """One vehicle behind a URL (module docstring). Subclasses set ``scheme``.

    Options every adapter takes: ``setpoint_hz`` (the streaming rate), ``max_speed`` (m/s) and
    ``max_yaw_rate`` (rad/s), the adapter's last guard after the supervisor's (`clamp_command`
    on every setpoint), ``command_timeout_s`` (a streaming adapter holds once no `send` came for
    this long; default five setpoint periods, at least 0.5 s) and ``log``, a callable taking one
    line of text (default: the ``depthnet.drone`` logger at INFO).
    """

    scheme: str = ""
    #: "map" when the vehicle reports a position (odometry), else "body"
    frame: str = "body"

    def __init__(
        self,
        url: str,
        *,
        setpoint_hz: float = 20.0,
        max_speed: float = DEFAULT_MAX_SPEED,
        max_yaw_rate: float = DEFAULT_MAX_YAW_RATE,
        command_timeout_s: float | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        if command_timeout_s is None and isinstance(setpoint_hz, int | float) and setpoint_hz > 0:
            command_timeout_s = max(0.5, 5.0 / setpoint_hz)
        for name, v in (
            ("setpoint_hz", setpoint_hz),
            ("max_speed", max_speed),
            ("max_yaw_rate", max_yaw_rate),
            ("command_timeout_s", command_timeout_s),
        ):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{url}: {name} must be a positive number, got {v!r}")
        self.url = url
        self.setpoint_hz = float(setpoint_hz)
        self.max_speed = float(max_speed)
        self.max_yaw_rate = float(max_yaw_rate)
        self.command_timeout_s = float(command_timeout_s)
        self.log = log or logging.getLogger("depthnet.drone").info
        self.last: VelocityCommand = HOLD
        #: when `send` last set ``last`` (None: a command of the adapter's own, e.g. its take-off's)
        self.last_at: float | None = None
        #: setpoints streamed as a hold because no `send` came for ``command_timeout_s``
        self.stale_holds = 0
        self._stale = False
        self.lock = threading.Lock()

    def clamp(self, cmd: VelocityCommand) -> VelocityCommand:
        """`clamp_command` with this adapter's bounds."""
        return clamp_command(cmd, self.max_speed, self.max_yaw_rate)

    def accept(self, cmd: VelocityCommand) -> None:
        """Keep ``cmd`` (a `send`) as the command to stream, stamped now."""
        with self.lock:
            self.last, self.last_at = cmd, time.monotonic()

    def own(self, cmd: VelocityCommand) -> None:
        """Stream ``cmd``, a command of the adapter's own (take-off, the zero velocity after it):
        no watchdog until the next `send`."""
        with self.lock:
            self.last, self.last_at = cmd, None

    def streamed(self, now: float) -> VelocityCommand:
        """The command a streaming adapter sends ``now``: the last one, or a hold when the last
        `send` is older than ``command_timeout_s`` (counted in ``stale_holds``; logged once per
        stall, and once when commands come again)."""
        with self.lock:
            cmd, at = self.last, self.last_at
        stale = at is not None and now - at > self.command_timeout_s
        if stale != self._stale:
            self._stale = stale
            if stale:
                self.log(
                    f"{self.url}: no command for {now - at:.2f} s (command_timeout_s "
                    f"{self.command_timeout_s:g}): holding until the next one"
                )
            else:
                self.log(f"{self.url}: commands again ({self.stale_holds} setpoints held so far)")
        if stale:
            self.stale_holds += 1
            return HOLD
        return cmd

    @abstractmethod
    def connect(self, timeout_s: float = 5.0) -> None: ...

    def takeoff(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        raise DroneError(f"{self.url}: this drone does not take off on command")

    @abstractmethod
    def send(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> None: ...

    def hold(self) -> None:
        self.send(HOLD)

    @abstractmethod
    def land(self, timeout_s: float = 30.0) -> None: ...

    def hover(self) -> None:
        raise DroneError(f"{self.url}: this drone has no hold mode to hover in (use --on-exit land)")

    @abstractmethod
    def telemetry(self) -> Telemetry: ...

    def stats(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:  # noqa: B027 - an adapter without resources has nothing to close
        """Stop streaming and release the link (idempotent)."""

    def __enter__(self) -> DroneAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: URL scheme -> factory(url, **options) -> DroneAdapter
DRONES: dict[str, Callable[..., DroneAdapter]] = {}


def register(scheme: str) -> Callable:
    """Class decorator: the adapter for URLs ``scheme:...`` (``scheme://...``)."""

    def deco(cls):
        DRONES[scheme] = cls
        cls.scheme = scheme
        return cls

    return deco


def scheme_of(url: str) -> str:
    """The scheme of a drone URL: ``none``, ``udp``, ``mavlink``, ``tello``, ..."""
    if not isinstance(url, str) or not url.strip():
        raise ValueError(
            f"--drone: expected none, udp://HOST:PORT, mavlink:CONNECTION or tello://HOST, got {url!r}"
        )
    return url.split(":", 1)[0].lower() if ":" in url else url.lower()


def _load_builtin(scheme: str) -> None:
    import importlib

    module = {
        "udp": "depthnet.drone.udp",
        "mavlink": "depthnet.drone.mavlink",
        "tello": "depthnet.drone.tello",
        "sim": "depthnet.sim.adapter",
    }
    if scheme in module and scheme not in DRONES:
        importlib.import_module(module[scheme])


def open_drone(url: str, **options: Any) -> DroneAdapter:
    """The adapter for ``url`` (not yet connected); ValueError for an unknown scheme or a malformed URL."""
    scheme = scheme_of(url)
    _load_builtin(scheme)
    if scheme not in DRONES:
        known = ", ".join(sorted({"none", "udp", "mavlink", "tello", *DRONES}))
        raise ValueError(f"--drone {url!r}: unknown drone scheme {scheme!r}; known: {known}")
    return DRONES[scheme](url, **options)


@register("none")
class NoDrone(DroneAdapter):
    """Computes, logs and records the commands; sends nothing (the default)."""

    def __init__(self, url: str = "none", **options: Any) -> None:
        super().__init__(url, **options)
        self.sent = 0
        self.landed = False

    def connect(self, timeout_s: float = 5.0) -> None:
        pass

    def send(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> None:
        with self.lock:
            self.last = cmd
            self.sent += 1

    def land(self, timeout_s: float = 30.0) -> None:
        self.landed = True

    def hover(self) -> None:
        pass

    def telemetry(self) -> Telemetry:
        return Telemetry(t=time.monotonic(), link_alive=True)

    def stats(self) -> dict[str, Any]:
        return {"setpoints_sent": self.sent}
