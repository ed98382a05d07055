"""Live transports of the ground station: JSON lines in (stdin or UDP), JSON datagrams out (UDP).

:class:`LineReader` receives the detector's lines while the depth runs: a daemon thread reads
JSON lines from a text stream (``"-"`` = stdin, a pipe, a file) or from a UDP socket bound to
``udp://HOST:PORT`` (each datagram holds one or more newline-separated lines), decodes each with
``json.loads`` and hands the object to a caller-given parser::

    parser(obj, where) -> (frame: int | None, timestamp: float | None, items: list)

``where`` names the line ("udp 127.0.0.1:40001 #12", "<stdin>:3") for messages; the parser
raises (ValueError, KeyError, TypeError...) on a bad line. A line is stored by its frame index
when it has one, else by its timestamp (seconds, on the frame source's clock); several lines for
one key are merged. Bad lines (not UTF-8, not JSON, refused by the parser, neither frame nor
timestamp) are counted in ``bad``, the first ``report_first`` are logged and kept in
``bad_examples``; they never stop the reader.

:meth:`LineReader.lookup` gives the items of a frame (by index, else the nearest timestamp
within ``tolerance``) and marks the frame as published. A line that arrives for a frame already
published is counted in ``late`` (and still stored): with a frame index, when it is <= the
highest published index; with a timestamp only, when it is <= the latest published timestamp
(its nearest frame is then one already processed, since frames arrive in order). The store keeps
at most ``capacity`` entries per key kind, dropping the oldest. :meth:`LineReader.wait_for`
blocks until a frame's line can be looked up (it came, or a line for a later frame did, or the
reader ended), for callers that trade a bounded delay for fewer late lines.

:class:`UdpCommandSender` sends one JSON object per datagram (compact, newline-terminated, so
a :class:`LineReader` can read them too); :func:`parse_url` reads ``udp://HOST:PORT``.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import sys
import threading
import time
from bisect import bisect_left, insort
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, Any
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65507  # the largest UDP payload over IPv4
Parser = Callable[[Any, str], "tuple[int | None, float | None, list]"]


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


def _udp_socket(host: str, port: int) -> tuple[socket.socket, tuple]:
    try:
        family, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except socket.gaierror as e:  # an unknown host name
        raise ValueError(
            f"udp://{host}:{port}: cannot resolve the host {host!r} ({e.strerror or e})"
        ) from None
    return socket.socket(family, socket.SOCK_DGRAM), addr


@dataclass
class Entry:
    """What arrived for one frame index or one timestamp."""

    frame: int | None
    timestamp: float | None
    items: list = field(default_factory=list)
    received: float = 0.0  # time.monotonic() of the latest line merged into it
    late: bool = False


class LineReader:
    """JSON lines from a text stream or a UDP socket, stored for lookup by frame or timestamp.

    ``source``: ``"udp://HOST:PORT"`` (bound here; port 0 picks a free one, see ``address``),
    ``"-"`` for stdin, or a readable text (or bytes) stream. ``close()`` stops the thread: at
    once for UDP; a stream reader blocked in ``readline`` stops at its next line or at EOF (the
    thread is a daemon and never holds the process). The stream is not closed (the caller owns it).
    """

    def __init__(
        self,
        source: str | IO,
        parser: Parser,
        *,
        tolerance: float = 0.5 / 30.0,
        capacity: int = 10000,
        report_first: int = 5,
        poll_s: float = 0.1,
    ) -> None:
        self.parser, self.tolerance, self.capacity = parser, float(tolerance), int(capacity)
        self.report_first = int(report_first)
        self.lines = self.bad = self.late = 0
        self.bad_examples: list[str] = []
        self.address: tuple[str, int] | None = None
        self._by_frame: dict[int, Entry] = {}
        self._times: list[float] = []
        self._by_time: dict[float, Entry] = {}
        self._published_frame: int | None = None
        self._published_time: float | None = None
        self._newest_frame: int | None = None  # the highest frame index received
        self._newest_time: float | None = None  # the latest timestamp received
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._stream: IO | None = None
        if isinstance(source, str) and source.startswith("udp://"):
            host, port = parse_url(source)
            self._sock, addr = _udp_socket(host, port)
            self._sock.bind(addr)
            self._sock.settimeout(poll_s)
            self.address = self._sock.getsockname()[:2]
            self.name = f"udp {self.address[0]}:{self.address[1]}"
            target = self._run_udp
        elif isinstance(source, str):
            if source != "-":
                raise ValueError(f"source must be '-' (stdin), udp://HOST:PORT or a stream, got {source!r}")
            self._stream, self.name, target = sys.stdin, "<stdin>", self._run_stream
        else:
            self._stream, target = source, self._run_stream
            self.name = str(getattr(source, "name", "<stream>"))
        self._thread = threading.Thread(target=target, name=f"LineReader {self.name}", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- reading (reader thread)
    def _run_stream(self) -> None:
        n = 0
        try:
            while not self._stop.is_set():
                line = self._stream.readline()
                if not line:
                    break
                n += 1
                self.feed(line, f"{self.name}:{n}")
        except (OSError, ValueError) as e:  # a closed or broken stream ends the reader
            log.warning("%s: reading stopped (%s)", self.name, e)
        finally:
            self._finish()

    def _run_udp(self) -> None:
        n = 0
        try:
            while not self._stop.is_set():
                try:
                    data, _ = self._sock.recvfrom(MAX_DATAGRAM + 1)
                except TimeoutError:
                    continue
                n += 1
                for k, line in enumerate(data.split(b"\n")):
                    if line.strip():
                        self.feed(line, f"{self.name} #{n}" + (f".{k}" if k else ""))
        except OSError as e:
            if not self._stop.is_set():
                log.warning("%s: reading stopped (%s)", self.name, e)
        finally:
            self._finish()

    def _finish(self) -> None:
        with self._cond:
            self._stop.set()
            self._cond.notify_all()

    def feed(self, line: str | bytes, where: str = "<fed>") -> bool:
        """Parse and store one line (the reader thread calls this; usable directly); False if bad."""
        if isinstance(line, bytes):
            try:
                line = line.decode("utf-8")
            except UnicodeDecodeError:
                return self._bad(where, "not UTF-8 text")
        if not line.strip():
            return True
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            return self._bad(where, f"not valid JSON ({e.msg} at column {e.colno})")
        try:
            frame, timestamp, items = self.parser(obj, where)
        except Exception as e:  # any refusal of the caller's parser is a bad line
            return self._bad(where, str(e) or type(e).__name__)
        if frame is None and (timestamp is None or not math.isfinite(timestamp)):
            return self._bad(where, "needs a frame index or a finite timestamp")
        now = time.monotonic()
        with self._cond:
            self.lines += 1
            if frame is not None:
                frame = int(frame)
                entry = self._by_frame.get(frame)
                if entry is None:
                    entry = self._by_frame[frame] = Entry(frame, timestamp)
                late = self._published_frame is not None and frame <= self._published_frame
                if self._newest_frame is None or frame > self._newest_frame:
                    self._newest_frame = frame
            else:
                timestamp = float(timestamp)
                entry = self._by_time.get(timestamp)
                if entry is None:
                    entry = self._by_time[timestamp] = Entry(None, timestamp)
                    insort(self._times, timestamp)
                late = self._published_time is not None and timestamp <= self._published_time
                if self._newest_time is None or timestamp > self._newest_time:
                    self._newest_time = timestamp
            entry.items.extend(items)
            entry.received = now
            entry.late = entry.late or late
            self.late += int(late)
            self._trim()
            self._cond.notify_all()
        return True

    def _bad(self, where: str, why: str) -> bool:
        with self._cond:
            self.bad += 1
            report = len(self.bad_examples) < self.report_first
            if report:
                self.bad_examples.append(f"{where}: {why}")
            self._cond.notify_all()
        if report:
            log.warning("%s: bad line ignored: %s", where, why)
        return False

    def _trim(self) -> None:
        while len(self._by_frame) > self.capacity:
            del self._by_frame[next(iter(self._by_frame))]
        while len(self._times) > self.capacity:
            del self._by_time[self._times.pop(0)]

    # ----------------------------------------------------------------- lookup (caller thread)
    def entry(self, frame_index: int, timestamp: float | None = None) -> Entry | None:
        """The entry for a frame (by index, else the nearest timestamp within ``tolerance``), or
        None; marks the frame as published either way."""
        with self._cond:
            if self._published_frame is None or frame_index > self._published_frame:
                self._published_frame = int(frame_index)
            if timestamp is not None and (self._published_time is None or timestamp > self._published_time):
                self._published_time = float(timestamp)
            if frame_index in self._by_frame:
                return self._by_frame[frame_index]
            t = None if timestamp is None else self._nearest_time(timestamp)
            return None if t is None else self._by_time[t]

    def _nearest_time(self, timestamp: float) -> float | None:
        """The stored timestamp nearest to ``timestamp`` within ``tolerance`` (caller holds the lock)."""
        if not self._times:
            return None
        i = bisect_left(self._times, timestamp)
        t = min(
            (self._times[j] for j in (i - 1, i) if 0 <= j < len(self._times)),
            key=lambda v: abs(v - timestamp),
        )
        return t if abs(t - timestamp) <= self.tolerance else None

    def _answerable(self, frame_index: int, timestamp: float | None) -> bool:
        """Whether waiting longer cannot change the look-up of this frame (caller holds the lock)."""
        if self._stop.is_set() or frame_index in self._by_frame:
            return True
        if self._newest_frame is not None and self._newest_frame > frame_index:
            return True  # the producer has moved past this frame
        if timestamp is None or self._newest_time is None:
            return False
        return self._newest_time > timestamp + self.tolerance or self._nearest_time(timestamp) is not None

    def wait_for(self, frame_index: int, timestamp: float | None = None, timeout: float = 0.0) -> bool:
        """Block up to ``timeout`` s until the line of a frame arrived, a line for a later frame
        (index, or timestamp beyond ``tolerance``) arrived, or the reader ended; False on timeout.
        Marks nothing as published (the following :meth:`lookup` does)."""
        deadline = time.monotonic() + float(timeout)
        with self._cond:
            while not self._answerable(frame_index, timestamp):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def lookup(self, frame_index: int, timestamp: float | None = None) -> list:
        """The items received for a frame ([] when none); marks the frame as published."""
        found = self.entry(frame_index, timestamp)
        return [] if found is None else list(found.items)

    def wait_lines(self, count: int, timeout: float) -> bool:
        """Block until ``count`` lines (good or bad) arrived or the reader ended; False on timeout."""
        deadline = time.monotonic() + float(timeout)
        with self._cond:
            while self.lines + self.bad < count and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return self.lines + self.bad >= count

    @property
    def running(self) -> bool:
        """True while the reader thread runs (False after EOF, an error or close())."""
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the reader thread to end (EOF of a stream); True when it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def close(self, timeout: float = 1.0) -> None:
        """Stop the reader (see the class docstring) and release the socket."""
        self._stop.set()
        self._thread.join(timeout)
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> LineReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
        self.sock, self.address = _udp_socket(host, port)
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
