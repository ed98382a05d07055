"""Line readers (stream / UDP) and the UDP command sender, on the loopback address only."""

from __future__ import annotations

import ast
import io
import json
import os
import socket
import threading
import time
from pathlib import Path

import pytest

from depthnet.follow.types import Detection
from depthnet.station.transport import LineReader, UdpCommandSender, parse_url

TIMEOUT = 5.0


def boxes_parser(obj, where):
    """The boxes-line format of the ground station: {"frame"|"timestamp", "boxes": [...]}."""
    if not isinstance(obj, dict):
        raise ValueError(f"expected an object, got {type(obj).__name__}")
    dets = [Detection(tuple(float(b[k]) for k in ("x1", "y1", "x2", "y2")), b.get("label", "object"), b.get("score"))
            for b in obj.get("boxes", [])]  # fmt: skip
    return obj.get("frame"), obj.get("timestamp"), dets


def line(frame=None, timestamp=None, x1=1.0, label="person"):
    obj = {"boxes": [{"x1": x1, "y1": 2.0, "x2": x1 + 10, "y2": 30.0, "label": label, "score": 0.9}]}
    if frame is not None:
        obj["frame"] = frame
    if timestamp is not None:
        obj["timestamp"] = timestamp
    return json.dumps(obj) + "\n"


def udp_send(port: int, payload: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(payload, ("127.0.0.1", port))


def test_parse_url():
    assert parse_url("udp://127.0.0.1:5005") == ("127.0.0.1", 5005)
    assert parse_url("udp://localhost:0") == ("localhost", 0)
    assert parse_url("udp://[::1]:5005") == ("::1", 5005)
    for bad in ("tcp://127.0.0.1:5005", "udp://127.0.0.1", "udp://:5005", "127.0.0.1:5005", "udp://h:99999",
                "udp://h:port", "udp://h:5005/x", None):  # fmt: skip
        with pytest.raises(ValueError, match="udp://HOST:PORT"):
            parse_url(bad)


def test_stream_reader_matches_frames_and_timestamps():
    text = "".join([line(frame=0), line(frame=2, x1=5.0), line(frame=2, x1=50.0), line(timestamp=0.5), "\n"])
    text += "not json\n" + json.dumps([1, 2]) + "\n" + json.dumps({"boxes": []}) + "\n" + line(frame=1)
    reader = LineReader(io.StringIO(text), boxes_parser, tolerance=0.02)
    assert reader.join(TIMEOUT) and not reader.running  # EOF ends the thread
    assert (reader.lines, reader.bad) == (5, 3)
    assert len(reader.bad_examples) == 3 and "not valid JSON" in reader.bad_examples[0]
    assert "frame index or a finite timestamp" in reader.bad_examples[2]
    assert [d.box[0] for d in reader.lookup(2, None)] == [5.0, 50.0]  # merged
    assert reader.lookup(0, 0.0)[0].label == "person"
    assert len(reader.lookup(3, 0.51)) == 1  # by the nearest timestamp
    assert reader.lookup(4, 0.6) == []  # out of tolerance
    assert reader.late == 0
    entry = reader.entry(2)
    assert entry.frame == 2 and entry.received <= time.monotonic()
    reader.close()


def test_stdin_form_through_a_pipe_and_late_lines():
    r, w = os.pipe()
    rf, wf = os.fdopen(r, "r"), os.fdopen(w, "w")
    try:
        reader = LineReader(rf, boxes_parser)
        wf.write(line(frame=0) + line(frame=1))
        wf.flush()
        assert reader.wait_lines(2, TIMEOUT)
        assert len(reader.lookup(1, 1 / 30)) == 1  # frame 1 published
        assert reader.lookup(2, 2 / 30) == []  # frame 2 published before its line came
        wf.write(line(frame=2) + line(frame=1, x1=7.0) + line(frame=3) + line(timestamp=0.01))
        wf.flush()
        assert reader.wait_lines(6, TIMEOUT)
        assert reader.late == 3  # frames 2 and 1, and a timestamp before 2/30 s
        assert reader.entry(2).late and not reader.entry(3).late
        assert reader.running
    finally:
        wf.close()
    assert reader.join(TIMEOUT)
    rf.close()


def test_dash_means_stdin(monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO(line(frame=4)))
    reader = LineReader("-", boxes_parser)
    assert reader.join(TIMEOUT) and reader.name == "<stdin>" and len(reader.lookup(4)) == 1
    with pytest.raises(ValueError, match="stdin"):
        LineReader("boxes.jsonl", boxes_parser)


def test_udp_reader_with_a_producer_thread():
    with LineReader("udp://127.0.0.1:0", boxes_parser, report_first=2) as reader:
        host, port = reader.address
        assert host == "127.0.0.1" and port > 0

        def produce():
            for i in range(20):
                udp_send(port, line(frame=i, x1=float(i)).encode())
            udp_send(port, (line(frame=20) + line(timestamp=1.5)).encode())  # two lines, one datagram
            udp_send(port, b"\xff\xfe garbage")
            udp_send(port, b"{broken")
            udp_send(port, b'{"frame": 21, "boxes": [{"x1": 1}]}')  # refused by the parser

        producer = threading.Thread(target=produce)
        producer.start()
        producer.join(TIMEOUT)
        assert reader.wait_lines(25, TIMEOUT)
        assert (reader.lines, reader.bad) == (22, 3)
        assert len(reader.bad_examples) == 2 and "not UTF-8" in reader.bad_examples[0]
        for i in range(21):
            assert len(reader.lookup(i, i / 30)) == 1
        assert reader.lookup(7)[0].box[0] == 7.0
        assert len(reader.lookup(45, 1.5)) == 1
        assert reader.running
    assert not reader.running  # close() stops the UDP thread at once


def test_capacity_keeps_the_newest():
    reader = LineReader(io.StringIO("".join(line(frame=i) for i in range(12))), boxes_parser, capacity=5)
    assert reader.join(TIMEOUT)
    assert reader.lookup(6) == [] and len(reader.lookup(7)) == 1 and len(reader.lookup(11)) == 1


def test_udp_command_sender_delivers_json_datagrams():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(TIMEOUT)
        port = rx.getsockname()[1]
        cmds = [
            {"mode": "TRACK", "psi_c": 0.1 * i, "x_c": 1.0, "y_c": None, "box": [1, 2, 3, 4]}
            for i in range(5)
        ]
        with UdpCommandSender(f"udp://127.0.0.1:{port}") as tx:
            for c in cmds:
                assert tx.send(c)
            assert tx.sent == 5 and tx.errors == 0
            got = [json.loads(rx.recvfrom(65536)[0]) for _ in cmds]
            assert got == cmds
            with pytest.raises(ValueError):
                tx.send({"x": float("nan")})
            with pytest.raises(ValueError, match="exceeds one UDP datagram"):
                tx.send({"x": "a" * 70000})
    with pytest.raises(ValueError, match="port other than 0"):
        UdpCommandSender("udp://127.0.0.1:0")


def test_commands_read_back_by_a_line_reader():
    with LineReader("udp://127.0.0.1:0", lambda obj, where: (obj["frame"], None, [obj])) as reader:
        with UdpCommandSender(f"udp://127.0.0.1:{reader.address[1]}") as tx:
            tx.send({"frame": 3, "mode": "SEARCH"})
        assert reader.wait_lines(1, TIMEOUT)
        assert reader.lookup(3) == [{"frame": 3, "mode": "SEARCH"}]


def test_module_is_torch_free():
    import depthnet.station.transport as mod

    tree = ast.parse(Path(mod.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    # torch-free, and of depthnet only the UDP leaf (itself standard library only)
    assert not [
        n for n in names if n.split(".")[0] == "torch" or (n.startswith("depthnet") and n != "depthnet.udp")
    ]


def test_wait_for_a_frame_line():
    r, w = os.pipe()
    rf, wf = os.fdopen(r, "r"), os.fdopen(w, "w")
    try:
        reader = LineReader(rf, boxes_parser, tolerance=0.01)
        t0 = time.monotonic()
        assert not reader.wait_for(0, 0.0, timeout=0.2)  # nothing came: the timeout
        assert time.monotonic() - t0 >= 0.2
        wf.write(line(frame=0) + line(frame=2) + line(timestamp=1.0))
        wf.flush()
        assert reader.wait_for(0, 0.0, timeout=TIMEOUT)  # its line came
        assert reader.wait_for(1, 1 / 30, timeout=TIMEOUT)  # frame 2's line came: 1 has none
        assert reader.lookup(1, 1 / 30) == []
        assert reader.wait_for(9, 1.005, timeout=TIMEOUT)  # a timestamp within the tolerance
        assert not reader.wait_for(10, 1.2, timeout=0.05)  # beyond every timestamp received
        assert reader.lookup(0) and not reader.late  # waiting marks nothing as published
    finally:
        wf.close()
    assert reader.join(TIMEOUT) and reader.wait_for(10, 1.2, timeout=TIMEOUT)  # the stream ended
    rf.close()
