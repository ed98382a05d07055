"""The Tello's video as a ground-station frame source: H.264 over UDP, decoded with PyAV.

The Tello sends its camera (960x720, about 30 fps) as a raw H.264 Annex B byte stream in UDP
datagrams to port 11111 of the client that sent ``streamon``; a frame spans several datagrams.
`TelloVideoSource` binds that port, feeds every datagram to PyAV's H.264 parser (which finds the
frame boundaries), decodes the packets and yields each picture as a BGR `Frame`, stamped when it
was decoded. It is live (``live = True``): `tello_source` wraps it in the station's
`NewestFrameSource` so the runner only ever gets the newest frame. The stream ends ("stream lost")
after ``stall_s`` without a datagram; undecodable data (the stream joined mid-GOP, a lost
datagram) is skipped until the next key frame, counted in ``decode_errors``.

``start_stream``: send ``command`` and ``streamon`` to the Tello first (from this source's own
socket), so ``--source tello`` works with any ``--drone``.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

from depthnet.drone.tello import parse_tello_url
from depthnet.station.sources import Frame, FrameSource, NewestFrameSource, SourceError


class TelloVideoSource(FrameSource):
    """Frames of the Tello's H.264 stream on UDP ``video_port`` (module docstring)."""

    live = True
    fps = 30.0

    def __init__(
        self,
        url: str = "tello://",
        *,
        start_stream: bool = True,
        stall_s: float = 5.0,
        bind_host: str | None = None,
    ) -> None:
        import av  # the [drone] extra

        self.url = url
        self.conf = parse_tello_url(url)
        self.stall_s = float(stall_s)
        host = bind_host or ("127.0.0.1" if self.conf["host"].startswith("127.") else "0.0.0.0")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            self.sock.bind((host, self.conf["video_port"]))
        except OSError as e:
            self.sock.close()
            raise SourceError(
                f"{url}: cannot listen for the video on UDP {self.conf['video_port']}: {e}"
            ) from e
        self.sock.settimeout(0.2)
        self.codec = av.CodecContext.create("h264", "r")
        self.decode_errors = 0
        self.name = f"tello video {self.conf['host']} (UDP {self.conf['video_port']})"
        if start_stream:
            self._streamon()

    def _streamon(self) -> None:
        """``command`` then ``streamon``, each until ``ok`` (2 s); SourceError naming the URL."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.5)
            for text in ("command", "streamon"):
                deadline = time.monotonic() + 2.0
                while True:
                    s.sendto(text.encode(), (self.conf["host"], self.conf["port"]))
                    try:
                        if s.recvfrom(256)[0].strip().lower() == b"ok":
                            break
                    except TimeoutError:
                        pass
                    if time.monotonic() > deadline:
                        self.close()
                        raise SourceError(f"{self.url}: the Tello did not answer {text!r} within 2 s")

    def __iter__(self) -> Iterator[Frame]:
        import av

        index, start, last_data = 0, time.perf_counter(), time.monotonic()
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                if time.monotonic() - last_data > self.stall_s:
                    self.end_reason = f"stream lost (no video for {self.stall_s:g} s)"
                    return
                continue
            except OSError:  # closed
                self.end_reason = "closed"
                return
            last_data = time.monotonic()
            try:
                packets = self.codec.parse(data)
                pictures = [p for packet in packets for p in self.codec.decode(packet)]
            except av.error.FFmpegError:
                self.decode_errors += 1
                continue
            for picture in pictures:
                image = picture.to_ndarray(format="bgr24")
                now = time.perf_counter()
                yield Frame(index, now - start, image, capture_time=now)
                index += 1

    def close(self) -> None:
        self.sock.close()


def tello_source(url: str = "tello://", **kw) -> NewestFrameSource:
    """``--source tello`` / ``--source tello://HOST?video_port=N``: the Tello's video, newest frame only."""
    if url == "tello":
        url = "tello://"
    return NewestFrameSource(TelloVideoSource(url, **kw))
