"""``tello://HOST[:PORT][?state_port=8890&video_port=11111&rc_per_mps=12.5]``: a Ryze / DJI Tello
over its SDK text protocol, spoken directly over UDP (default ``192.168.10.1:8889``).

Why not djitellopy: it binds the fixed local ports 8889 / 8890 / 11111 and starts its threads
when a `Tello` is created (a second client, a test on loopback or a ground station that also
reads the video cannot share them), and it depends on opencv-python, which conflicts with the
opencv-python-headless the project installs (two cv2 packages in one environment). The protocol
is a handful of text commands, so the adapter speaks it itself with the standard library.

Sequence. `connect` sends ``command`` (SDK mode) until ``ok`` and fails with the URL named after
``timeout_s``; with ``streamon=1`` in the URL it sends ``streamon`` too. Then one thread listens
to the state stream (UDP ``state_port``: ``pitch:0;roll:0;yaw:0;vgx:0;...;tof:10;h:0;bat:87;...``,
`parse_state`) for battery, height and link alive, and one streams ``rc a b c d``: a new value at
most ``setpoint_hz`` times a second and the last one again every ``keepalive_s`` (0.5 s; the Tello
lands after 15 s without a command). `land` sends ``rc 0 0 0 0``, stops the stream and sends
``land`` after the last ``rc``. `hover` is refused (a Tello has no hold mode to leave it in).

Setpoints. The Tello has no position estimate to fly a map frame by, so ``frame`` is "body"
(FLU); a map-frame command becomes a hold and is counted. `rc_values` is the one place where a
command becomes ``rc``: a = right = -vy, b = forward = vx, c = up = vz, d = clockwise = -yaw rate,
each scaled and truncated toward zero into [-100, 100]. Scale: ``rc_per_mps`` = 12.5 rc per m/s
assumes rc 100 is 8 m/s, the Tello's top speed in its fast mode, and ``rc_per_radps`` = 57.3 rc per
rad/s assumes rc 100 is 100 deg/s, so that no rc command asks for more than ``max_speed`` /
``max_yaw_rate`` (in its default slow mode the Tello flies slower than asked; calibrate with the
URL's ``rc_per_mps``). The command is clamped to the bounds before it is scaled.

`TelloVideoSource` decodes the H.264 stream (UDP ``video_port``) with PyAV into BGR frames, a
`depthnet.station.sources.FrameSource`; `tello_source` wraps it in the station's newest-frame
live source.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from typing import Any
from urllib.parse import parse_qs, urlsplit

from depthnet.drone.base import DroneAdapter, DroneError, LinkWatch, register
from depthnet.follow.types import Telemetry, VelocityCommand

DEFAULT_HOST, DEFAULT_PORT, DEFAULT_STATE_PORT, DEFAULT_VIDEO_PORT = "192.168.10.1", 8889, 8890, 11111
#: rc units per m/s: rc 100 = 8 m/s (the Tello's top speed), so rc never exceeds the asked speed
RC_PER_MPS = 12.5
#: rc units per rad/s: rc 100 = 100 deg/s
RC_PER_RADPS = 100.0 / math.radians(100.0)
_QUERY = {"state_port", "video_port", "rc_per_mps", "streamon"}


def parse_tello_url(url: str) -> dict[str, Any]:
    """``tello://HOST[:PORT][?state_port=&video_port=&rc_per_mps=&streamon=]`` (``tello`` alone:
    the defaults) -> dict(host, port, state_port, video_port, rc_per_mps, streamon);
    ValueError naming the URL."""
    form = "tello://HOST[:PORT][?state_port=8890&video_port=11111]"
    if not isinstance(url, str) or not url.lower().startswith("tello"):
        raise ValueError(f"--drone {url!r}: expected {form}")
    if url.lower() in ("tello", "tello:", "tello://"):
        url = "tello://"
    elif not url.lower().startswith("tello://"):
        raise ValueError(f"--drone {url!r}: expected {form}")
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as e:
        raise ValueError(f"--drone {url!r}: {e}; expected {form}") from e
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - _QUERY)
    if unknown or parts.path not in ("", "/"):
        raise ValueError(f"--drone {url!r}: unknown {unknown or parts.path!r}; expected {form}")
    out: dict[str, Any] = {"host": parts.hostname or DEFAULT_HOST, "port": port or DEFAULT_PORT}
    for key, default, kind in (
        ("state_port", DEFAULT_STATE_PORT, int),
        ("video_port", DEFAULT_VIDEO_PORT, int),
        ("rc_per_mps", RC_PER_MPS, float),
        ("streamon", 0, int),
    ):
        raw = query.get(key, [None])[-1]
        try:
            out[key] = default if raw is None else kind(raw)
        except ValueError:
            raise ValueError(f"--drone {url!r}: {key}={raw!r} is not a number") from None
    for key in ("port", "state_port", "video_port"):
        if not 0 < out[key] < 65536:
            raise ValueError(f"--drone {url!r}: {key} {out[key]} is not in 1..65535")
    if not (math.isfinite(out["rc_per_mps"]) and out["rc_per_mps"] > 0):
        raise ValueError(f"--drone {url!r}: rc_per_mps must be positive")
    return out


def rc_values(
    cmd: VelocityCommand,
    *,
    max_speed: float,
    max_yaw_rate: float,
    rc_per_mps: float = RC_PER_MPS,
    rc_per_radps: float = RC_PER_RADPS,
) -> tuple[int, int, int, int]:
    """The ``rc a b c d`` of a body-frame (FLU, CCW-positive) command: a right, b forward, c up,
    d clockwise, the project's left and counter-clockwise axes negated; clamped to the bounds,
    scaled, truncated toward zero and clipped to [-100, 100]. A hold or a map-frame command is
    all zeros."""
    from depthnet.drone.base import clamp_command

    if cmd.hold or cmd.frame != "body":
        return 0, 0, 0, 0
    c = clamp_command(cmd, max_speed, max_yaw_rate)

    def rc(v: float, scale: float) -> int:
        return max(-100, min(100, int(v * scale)))  # int() truncates toward zero

    return rc(-c.vy, rc_per_mps), rc(c.vx, rc_per_mps), rc(c.vz, rc_per_mps), rc(-c.yaw_rate, rc_per_radps)


def parse_state(packet: bytes | str) -> dict[str, float]:
    """One state packet (``key:value;`` pairs) -> {key: float}; unparsable pairs are skipped."""
    text = packet.decode("ascii", "replace") if isinstance(packet, bytes) else packet
    out = {}
    for pair in text.strip().split(";"):
        key, sep, value = pair.partition(":")
        if sep:
            try:
                out[key.strip()] = float(value)
            except ValueError:
                continue
    return out


@register("tello")
class TelloDrone(DroneAdapter):
    """A Tello behind ``tello://HOST`` (module docstring). ``keepalive_s``: the last rc again after
    this long; ``link_timeout_s``: no state packet for this long = link lost."""

    frame = "body"

    def __init__(
        self, url: str, *, keepalive_s: float = 0.5, link_timeout_s: float = 2.0, **options: Any
    ) -> None:
        super().__init__(url, **options)
        self.conf = parse_tello_url(url)
        self.address = (self.conf["host"], self.conf["port"])
        self.keepalive_s, self.link_timeout_s = float(keepalive_s), float(link_timeout_s)
        self.link = LinkWatch(url, self.link_timeout_s, "state packet", self.log)
        self.sock: socket.socket | None = None
        self.state_sock: socket.socket | None = None
        self._replies: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._streaming = False
        self._threads: list[threading.Thread] = []
        self.state: dict[str, float] = {}
        self._state_t: float | None = None
        self.rc_sent = self.keepalives = self.map_without_odometry = 0
        self.largest_gap_s = 0.0
        self._last_rc_t: float | None = None
        self._last_rc: tuple[int, int, int, int] | None = None

    # ---- the text protocol ------------------------------------------------------------------
    def _send_text(self, text: str) -> None:
        if self.sock is None:
            raise DroneError(f"{self.url}: not connected")
        try:
            self.sock.sendto(text.encode("ascii"), self.address)
        except OSError as e:
            self.log(f"{self.url}: {text!r} not sent: {e}")

    def request(self, text: str, timeout_s: float = 5.0, retry_s: float | None = None) -> str:
        """Send ``text`` and return the Tello's reply (``ok``, ``error ...``, a value); DroneError
        naming the URL without one within ``timeout_s``. ``retry_s``: send again this often."""
        deadline = time.monotonic() + timeout_s
        while True:
            sent = time.monotonic()
            self._send_text(text)
            until = min(deadline, sent + retry_s) if retry_s else deadline
            with self._cond:
                if self._cond.wait_for(
                    lambda sent=sent: any(t >= sent for t, _ in self._replies), max(0.0, until - sent)
                ):
                    reply = next(r for t, r in self._replies if t >= sent)
                    self._replies.clear()
                    return reply
            if time.monotonic() >= deadline:
                raise DroneError(
                    f"{self.url}: no reply to {text!r} within {timeout_s:g} s (Tello silent or unreachable)"
                )

    def _ok(self, text: str, timeout_s: float = 5.0, retry_s: float | None = None) -> None:
        reply = self.request(text, timeout_s, retry_s)
        if reply.strip().lower() != "ok":
            raise DroneError(f"{self.url}: {text!r} answered {reply!r}")

    def _read_replies(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            with self._cond:
                self._replies.append((time.monotonic(), data.decode("ascii", "replace").strip()))
                del self._replies[:-20]
                self._cond.notify_all()

    def _read_state(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.state_sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            state = parse_state(data)
            if state:
                with self._cond:
                    self.state, self._state_t = state, time.monotonic()

    def _stream(self) -> None:
        period = 1.0 / self.setpoint_hz
        while not self._stop.wait(period):
            if not self._streaming:
                continue
            cmd = self.streamed(time.monotonic())
            rc = rc_values(
                cmd,
                max_speed=self.max_speed,
                max_yaw_rate=self.max_yaw_rate,
                rc_per_mps=self.conf["rc_per_mps"],
            )
            now = time.monotonic()
            due = self._last_rc_t is None or now - self._last_rc_t >= self.keepalive_s
            if rc != self._last_rc or due:
                self._send_rc(rc, keepalive=rc == self._last_rc)

    def _send_rc(self, rc: tuple[int, int, int, int], keepalive: bool = False) -> None:
        now = time.monotonic()
        self._send_text("rc {} {} {} {}".format(*rc))
        if self._last_rc_t is not None:
            self.largest_gap_s = max(self.largest_gap_s, now - self._last_rc_t)
        self._last_rc_t, self._last_rc = now, rc
        self.rc_sent += 1
        self.keepalives += keepalive

    # ---- the adapter interface --------------------------------------------------------------
    def connect(self, timeout_s: float = 5.0) -> None:
        local = "127.0.0.1" if self.conf["host"].startswith("127.") else "0.0.0.0"
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((local, 0))
            self.sock.settimeout(0.2)
            self.state_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.state_sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.state_sock.bind((local, self.conf["state_port"]))
            self.state_sock.settimeout(0.2)
        except OSError as e:
            self.close()
            raise DroneError(
                f"{self.url}: cannot open the UDP sockets (state port {self.conf['state_port']}): {e}"
            ) from e
        for name, target in (
            ("replies", self._read_replies),
            ("state", self._read_state),
            ("rc", self._stream),
        ):
            t = threading.Thread(target=target, name=f"tello {name} {self.url}", daemon=True)
            t.start()
            self._threads.append(t)
        try:
            self._ok("command", timeout_s, retry_s=0.5)
            if self.conf["streamon"]:
                self._ok("streamon", timeout_s)
            battery = self.request("battery?", 2.0)
        except DroneError:
            self.close()
            raise
        self.log(f"{self.url}: SDK mode, battery {battery}%")
        self._streaming = True

    def takeoff(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        """``takeoff`` (the Tello climbs to about 0.8 m by itself), then up on rc within
        max_speed until the state's height ``h`` reaches ``altitude_m``."""
        self._streaming = False
        try:
            self._ok("takeoff", min(timeout_s, 20.0))
            deadline = time.monotonic() + timeout_s
            climb = VelocityCommand(vz=self.max_speed, frame="body")
            while self.state.get("h", 0.0) / 100.0 < 0.95 * altitude_m:
                if time.monotonic() > deadline:
                    raise DroneError(
                        f"{self.url}: take-off to {altitude_m:g} m not reached within {timeout_s:g} s"
                    )
                self.own(climb)
                self._streaming = True
                time.sleep(0.05)
        finally:
            self.own(VelocityCommand(frame="body"))
            self._streaming = True

    def send(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> None:
        if not cmd.hold and cmd.frame != "body":
            self.map_without_odometry += 1
        self.accept(cmd)

    def land(self, timeout_s: float = 30.0) -> None:
        """``rc 0 0 0 0``, stop the rc stream, then ``land`` (its ``ok`` comes once on the ground)."""
        if self.sock is None:
            return
        self._streaming = False
        time.sleep(1.5 / self.setpoint_hz)  # a stream tick in progress ends before the last rc
        self._send_rc((0, 0, 0, 0))
        self._ok("land", timeout_s)
        self.log(f"{self.url}: landed")

    def telemetry(self) -> Telemetry:
        now = time.monotonic()
        with self._cond:
            state, t = dict(self.state), self._state_t
        alive = self.link.update(now, t)
        return Telemetry(
            t=t or now,
            link_alive=alive,
            battery=state.get("bat"),
            in_air=None if "h" not in state else state["h"] > 0,
        )

    def stats(self) -> dict[str, Any]:
        return {
            "setpoints_sent": self.rc_sent,
            "link_losses": self.link.losses,
            "stale_holds": self.stale_holds,
            "keepalives": self.keepalives,
            "largest_gap_s": self.largest_gap_s,
            "map_without_odometry": self.map_without_odometry,
        }

    def close(self) -> None:
        self._stop.set()
        self._streaming = False
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(1.0)
        self._threads = []
        for s in (self.sock, self.state_sock):
            if s is not None:
                s.close()
        self.sock = self.state_sock = None
