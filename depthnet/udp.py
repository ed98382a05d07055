"""UDP endpoints: ``udp://HOST:PORT`` URLs and the JSON datagram sender (standard library only).

The ground station reads box lines from a UDP socket (`depthnet.station.transport.LineReader`)
and the ``udp://`` drone adapter (`depthnet.drone.udp`) sends its command datagrams with
`UdpCommandSender`.
"""

from __future__ import annotations

import json
import socket
from typing import Any
from urllib.parse import urlsplit

MAX_DATAGRAM = 65507  # the largest UDP payload over IPv4


def parse_url(url: str) -> tuple[str, int]:
    """``"udp://HOST:PORT"`` -> (HOST, PORT); IPv6 hosts in brackets (``udp://[::1]:5005``).

    PORT 0 (an ephemeral port, for binding) is accepted; ValueError for anything else.
    """
    hint = f"expected udp://HOST:PORT (e.g. udp://127.0.0.1:5005), got {url!r}"
    if not isinstance(url, str):
        raise ValueError(hint)
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{hint}: the port must be an integer in 0..65535") from None
    if parts.scheme != "udp" or not parts.hostname or port is None:
        raise ValueError(hint)
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise ValueError(f"{hint}: nothing may follow HOST:PORT")
    return parts.hostname, port


def udp_socket(host: str, port: int) -> tuple[socket.socket, tuple]:
    try:
        family, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except socket.gaierror as e:  # an unknown host name
        raise ValueError(
            f"udp://{host}:{port}: cannot resolve the host {host!r} ({e.strerror or e})"
        ) from None
    return socket.socket(family, socket.SOCK_DGRAM), addr


class UdpCommandSender:
    """One JSON datagram per command to ``udp://HOST:PORT``.

    ``send`` raises ValueError for an object JSON cannot encode strictly (NaN, infinity, an
    unknown type) or that exceeds one datagram; a network error (no route, refused) is counted
    in ``errors`` (``last_error`` keeps it) and ``send`` returns False, so a control loop
    survives a transient outage.
    """

    def __init__(self, url: str) -> None:
        host, port = parse_url(url)
        if port == 0:
            raise ValueError(f"{url!r}: a destination needs a port other than 0")
        self.url = url
        self.sock, self.address = udp_socket(host, port)
        self.sent = self.errors = 0
        self.last_error: OSError | None = None

    def send(self, obj: dict[str, Any]) -> bool:
        data = (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")
        if len(data) > MAX_DATAGRAM:
            raise ValueError(f"command of {len(data)} bytes exceeds one UDP datagram ({MAX_DATAGRAM})")
        try:
            self.sock.sendto(data, self.address)
        except OSError as e:
            self.errors += 1
            self.last_error = e
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> UdpCommandSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
