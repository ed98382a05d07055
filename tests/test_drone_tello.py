"""The Tello adapter against a stand-in Tello on 127.0.0.1 (the SDK's text protocol: replies ok /
error, a state stream), and the Tello video source on H.264 encoded here with PyAV."""

from __future__ import annotations

import math
import socket
import threading
import time
from fractions import Fraction

import numpy as np
import pytest

from depthnet.drone import DroneError, open_drone
from depthnet.drone.tello import RC_PER_MPS, parse_state, parse_tello_url, rc_values
from depthnet.follow.types import HOLD, VelocityCommand


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class StandInTello:
    """Answers the SDK commands on 127.0.0.1 and sends state packets to ``state_port`` at 10 Hz."""

    def __init__(self, answers: dict[str, str] | None = None, state: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.state_port = free_udp_port()
        self.url = f"tello://127.0.0.1:{self.port}?state_port={self.state_port}"
        self.answers = {"command": "ok", "streamon": "ok", "land": "ok", "takeoff": "ok", "battery?": "87"}
        self.answers.update(answers or {})
        self.received: list[tuple[float, str]] = []
        self.height = 0
        self.send_state = state
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def rcs(self) -> list[tuple[float, tuple[int, ...]]]:
        return [(t, tuple(int(v) for v in c.split()[1:])) for t, c in self.received if c.startswith("rc ")]

    def _run(self) -> None:
        next_state = time.monotonic()
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(1024)
                text = data.decode()
                self.received.append((time.monotonic(), text))
                if text == "takeoff":
                    self.height = 80
                elif text == "land":
                    self.height = 0
                if not text.startswith("rc "):  # rc commands get no reply
                    self.sock.sendto(self.answers.get(text, "error").encode(), peer)
            except TimeoutError:
                pass
            if self.send_state and time.monotonic() >= next_state:
                last_rc = self.rcs()[-1][1] if self.rcs() else (0, 0, 0, 0)
                self.height += last_rc[2]  # climbs on rc c
                packet = f"pitch:0;roll:0;yaw:12;vgx:0;vgy:0;vgz:0;templ:60;temph:62;tof:{self.height + 10};h:{self.height};bat:87;baro:1.5;time:0;agx:0.0;agy:0.0;agz:-1000.0;\r\n"
                out.sendto(packet.encode(), ("127.0.0.1", self.state_port))
                next_state += 0.1
        out.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


@pytest.fixture
def tello():
    t = StandInTello()
    yield t
    t.close()


def test_rc_signs_scale_and_clamp():
    kw = {"max_speed": 0.5, "max_yaw_rate": math.radians(45)}
    # forward 0.3, left 0.2, up 0.1 m/s, 0.2 rad/s counter-clockwise: a right, b forward, c up, d clockwise
    a, b, c, d = rc_values(VelocityCommand(0.3, 0.2, 0.1, 0.2, "body"), **kw)
    assert (a, b, c) == (int(-0.2 * RC_PER_MPS), int(0.3 * RC_PER_MPS), int(0.1 * RC_PER_MPS)) == (-2, 3, 1)
    assert d == int(-0.2 * 100 / math.radians(100)) == -11
    # far beyond the bounds: no rc asks for more than max_speed / max_yaw_rate
    a, b, c, d = rc_values(VelocityCommand(5.0, 0.0, 0.0, -5.0, "body"), **kw)
    assert (a, b, c) == (0, 6, 0) and b / RC_PER_MPS <= 0.5 and d == 45
    for v in [(1.0, 1.0, 1.0), (-3.0, 2.0, -0.4)]:
        a, b, c, _ = rc_values(VelocityCommand(*v, 0.0, "body"), **kw)
        assert math.sqrt(a * a + b * b + c * c) / RC_PER_MPS <= 0.5
    assert rc_values(VelocityCommand(900.0, 0, 0, 0, "body"), max_speed=100.0, max_yaw_rate=1.0)[1] == 100
    assert rc_values(HOLD, **kw) == (0, 0, 0, 0)
    assert rc_values(VelocityCommand(0.3, 0.0, 0.0, 0.0, "map"), **kw) == (0, 0, 0, 0)  # no map frame


def test_sequence_keepalive_and_land_after_the_last_rc(tello):
    drone = open_drone(tello.url, max_speed=0.5, command_timeout_s=30.0)  # one command held for 2 s
    drone.connect(3.0)
    try:
        assert [c for _, c in tello.received][:2] == ["command", "battery?"]
        assert drone.frame == "body"
        time.sleep(0.4)
        tel = drone.telemetry()
        assert tel.link_alive and tel.battery == 87 and tel.in_air is False
        drone.send(VelocityCommand(0.3, 0.2, 0.1, 0.2, "body"))
        time.sleep(0.3)
        assert tello.rcs()[-1][1] == (-2, 3, 1, -11)
        drone.send(VelocityCommand(5.0, 0.0, 0.0, 5.0, "body"))
        t0 = time.monotonic()
        time.sleep(2.0)  # no new command: the last rc again every keepalive_s
        later = [(t, rc) for t, rc in tello.rcs() if t > t0 + 0.2]
        assert all(rc == (0, 6, 0, -45) for _, rc in later) and len(later) >= 3
        times = [t for t, _ in tello.rcs() if t > t0]
        assert max(b - a for a, b in zip(times, times[1:], strict=False)) < 0.75
        drone.hold()
        time.sleep(0.3)
        assert tello.rcs()[-1][1] == (0, 0, 0, 0)
        with pytest.raises(DroneError, match="hold mode"):
            drone.hover()
        drone.land(3.0)
        time.sleep(0.8)
        cmds = [c for _, c in tello.received]
        assert cmds[-1] == "land" and cmds[-2] == "rc 0 0 0 0"  # nothing after land, an rc 0 just before
        assert drone.stats()["keepalives"] >= 3
    finally:
        drone.close()


def test_a_ground_station_that_stops_sending_gets_rc_zero(tello):
    """No `send` for command_timeout_s: the rc stream turns to ``rc 0 0 0 0`` (the Tello hovers)
    by itself, counted, and follows the next send again."""
    lines: list[str] = []
    drone = open_drone(tello.url, max_speed=0.5, command_timeout_s=0.5, log=lines.append)
    drone.connect(3.0)
    try:
        sent = time.monotonic()
        drone.send(VelocityCommand(0.3, 0.0, 0.0, 0.0, "body"))
        time.sleep(1.5)
        rcs = [(t, rc) for t, rc in tello.rcs() if t > sent]
        early = [rc for t, rc in rcs if t < sent + 0.4]
        assert early and early[-1] == (0, 3, 0, 0) and set(early) <= {(0, 3, 0, 0), (0, 0, 0, 0)}
        late = [rc for t, rc in rcs if t > sent + 0.7]
        assert late and set(late) == {(0, 0, 0, 0)}
        assert drone.stats()["stale_holds"] >= 10 and any("no command for" in line for line in lines)
        again = time.monotonic()
        drone.send(VelocityCommand(0.0, 0.2, 0.0, 0.0, "body"))
        time.sleep(0.3)
        assert [rc for t, rc in tello.rcs() if t > again][-1] == (-2, 0, 0, 0)
    finally:
        drone.close()


def test_a_lost_state_stream_is_the_link_lost_logged_and_counted(tello):
    lines: list[str] = []
    drone = open_drone(tello.url, link_timeout_s=1.0, log=lines.append)
    drone.connect(3.0)
    try:
        assert drone.telemetry().link_alive
        tello.send_state = False  # the Tello out of range: no state packets
        time.sleep(1.5)
        assert not drone.telemetry().link_alive and any("link lost: no state packet" in t for t in lines)
        tello.send_state = True
        time.sleep(0.5)
        assert drone.telemetry().link_alive and any("link back after" in t for t in lines)
        assert drone.stats()["link_losses"] == 1
    finally:
        drone.close()


def test_takeoff_climbs_on_rc_within_max_speed(tello):
    drone = open_drone(tello.url, max_speed=0.5)
    drone.connect(3.0)
    try:
        drone.takeoff(1.2, timeout_s=10.0)
        assert "takeoff" in [c for _, c in tello.received] and tello.height >= 114
        climbs = [rc for _, rc in tello.rcs() if rc[2] > 0]
        assert climbs and max(rc[2] for rc in climbs) == int(0.5 * RC_PER_MPS)
    finally:
        drone.close()


def test_silent_or_refusing_tello_is_reported_with_the_url():
    port = free_udp_port()
    url = f"tello://127.0.0.1:{port}?state_port={free_udp_port()}"
    t = time.monotonic()
    with pytest.raises(DroneError, match="no reply to 'command'") as e:
        open_drone(url).connect(1.5)
    assert url in str(e.value) and time.monotonic() - t < 3.0
    refusing = StandInTello({"command": "error"})
    try:
        with pytest.raises(DroneError, match="answered 'error'"):
            open_drone(refusing.url).connect(2.0)
        # nothing but the SDK handshake before the link is up
        assert {c for _, c in refusing.received} == {"command"}
    finally:
        refusing.close()


@pytest.mark.parametrize(
    "url",
    [
        "tello://host:notaport",
        "tello://127.0.0.1?bogus=1",
        "tello://h:99999",
        "tello:x",
        "tello://h?state_port=x",
    ],
)
def test_malformed_urls(url):
    with pytest.raises(ValueError, match="--drone") as e:
        open_drone(url)
    assert repr(url) in str(e.value)


def test_url_defaults_and_state_parser():
    conf = parse_tello_url("tello://")
    assert (conf["host"], conf["port"], conf["state_port"], conf["video_port"]) == (
        "192.168.10.1",
        8889,
        8890,
        11111,
    )
    assert parse_tello_url("tello")["host"] == "192.168.10.1"
    assert parse_tello_url("tello://10.0.0.2:9000?video_port=11112")["video_port"] == 11112
    state = parse_state(b"pitch:1;roll:-2;yaw:30;vgx:3;tof:95;h:80;bat:64;baro:12.5;junk;x:y;\r\n")
    assert state == {"pitch": 1, "roll": -2, "yaw": 30, "vgx": 3, "tof": 95, "h": 80, "bat": 64, "baro": 12.5}


def test_video_source_decodes_h264_over_udp():
    av = pytest.importorskip("av")
    from depthnet.station.tello_video import tello_source

    port = free_udp_port()
    source = tello_source(f"tello://127.0.0.1:9?video_port={port}", start_stream=False, stall_s=1.0)
    enc = av.CodecContext.create("libx264", "w")
    enc.width, enc.height, enc.pix_fmt = 96, 64, "yuv420p"
    enc.time_base = Fraction(1, 30)
    enc.options = {"tune": "zerolatency", "preset": "ultrafast"}
    colours = [(0, 0, 255), (0, 255, 0), (255, 0, 0)] * 4  # BGR: red, green, blue
    stream = bytearray()
    for i, bgr in enumerate(colours):
        img = np.zeros((64, 96, 3), np.uint8)
        img[:] = bgr
        frame = av.VideoFrame.from_ndarray(img, format="bgr24")
        frame.pts = i
        for packet in enc.encode(frame):
            stream += bytes(packet)
    for packet in enc.encode(None):
        stream += bytes(packet)
    got = []

    def read():
        for f in source:
            got.append(f)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    time.sleep(0.2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for i in range(0, len(stream), 1460):  # the Tello's datagram size
            out.sendto(stream[i : i + 1460], ("127.0.0.1", port))
            time.sleep(0.002)
    reader.join(4.0)
    source.close()
    assert got, "no frame decoded"
    img = got[-1].image
    assert img.shape == (64, 96, 3) and img.dtype == np.uint8
    assert "stream lost" in source.end_reason
    # the newest-frame source may drop frames, but each one it delivers is one of the colours sent
    for f in got:
        centre = f.image[32, 48].astype(int)
        assert min(np.abs(centre - np.array(c)).max() for c in colours[:3]) < 40, centre
    assert source.stats()["captured"] >= 6
