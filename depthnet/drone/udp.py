"""``udp://HOST:PORT``: the project's JSON command datagrams (``--commands`` is its alias).

Each `send` is one datagram (`depthnet.udp.UdpCommandSender`): the controller's
command as it was (``command``, `depthnet.follow.controller.Command.to_json`, schema in
docs/tracking.md) with the supervised velocity setpoint added: ``vx``, ``vy``, ``vz`` (m/s),
``yaw_rate`` (rad/s, counter-clockwise positive), ``v_frame`` ("map" ENU / "body" FLU) and
``v_hold`` (stop and hold), clamped to ``max_speed`` / ``max_yaw_rate``; the command's own
``frame`` stays the index of the video frame it was computed from. The ground station sends one
at every setpoint (``--setpoint-hz``), the latest frame's command with the supervisor's velocity
of that instant; before the first frame only the velocity fields (a hold). There is no link to
check (``connect`` only opens the socket); ``land`` / ``hover`` send one datagram with
``"action": "land"`` / ``"hover"``.
"""

from __future__ import annotations

from typing import Any

from depthnet.drone.base import DroneAdapter, register
from depthnet.follow.types import Telemetry, VelocityCommand


@register("udp")
class UdpDrone(DroneAdapter):
    """JSON datagrams to ``udp://HOST:PORT`` (module docstring)."""

    frame = "body"

    def __init__(self, url: str, *, frame: str = "body", **options: Any) -> None:
        from depthnet.udp import parse_url

        super().__init__(url, **options)
        try:
            host, port = parse_url(url)
        except ValueError as e:
            raise ValueError(f"--drone {url!r}: {e}") from e
        if port == 0:
            raise ValueError(f"--drone {url!r}: a destination needs a port other than 0")
        self.frame = frame
        self.sender = None
        self.failed = 0
        self.closed_sent = 0

    def connect(self, timeout_s: float = 5.0) -> None:
        from depthnet.udp import UdpCommandSender

        self.sender = UdpCommandSender(self.url)

    def datagram(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> dict[str, Any]:
        """The JSON object sent for ``cmd``: ``command`` plus the clamped velocity fields."""
        c = self.clamp(cmd)
        out = dict(command or {})
        out.update(vx=c.vx, vy=c.vy, vz=c.vz, yaw_rate=c.yaw_rate, v_frame=c.frame, v_hold=bool(c.hold))
        return out

    def send(self, cmd: VelocityCommand, command: dict[str, Any] | None = None) -> None:
        with self.lock:
            self.last = cmd
        if self.sender is not None and not self.sender.send(self.datagram(cmd, command)):
            self.failed += 1

    def _action(self, action: str) -> None:
        if self.sender is not None:
            self.sender.send(
                {**self.datagram(VelocityCommand(frame=self.frame, hold=True)), "action": action}
            )

    def land(self, timeout_s: float = 30.0) -> None:
        self._action("land")

    def hover(self) -> None:
        self._action("hover")

    def telemetry(self) -> Telemetry:
        import time

        return Telemetry(t=time.monotonic(), link_alive=self.sender is not None)

    def stats(self) -> dict[str, Any]:
        sent = self.closed_sent if self.sender is None else self.sender.sent
        return {"setpoints_sent": sent, "send_failed": self.failed}

    def close(self) -> None:
        if self.sender is not None:
            self.closed_sent = self.sender.sent  # the counters outlive the socket (the run's summary)
            self.sender.close()
            self.sender = None
