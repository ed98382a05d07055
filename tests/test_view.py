"""The live view (depthnet.view.server): a websockets client on 127.0.0.1 speaks the Foxglove
WebSocket protocol with it (handshake, serverInfo, channel advertisements, a subscribed
message); a port in use and a bad address are clear errors."""

from __future__ import annotations

import asyncio
import json
import re
import socket
import struct

import numpy as np
import pytest
import websockets

from depthnet.follow.types import Detection, Measurement
from depthnet.view.server import TOPICS, LiveView, ViewError, colourise, parse_view

SUBPROTOCOL = "foxglove.sdk.v1"  # the Foxglove WebSocket protocol as foxglove-sdk >= 0.2x names it


def publish(view: LiveView) -> None:
    img = np.zeros((24, 32, 3), np.uint8)
    depth = np.full((24, 32), 2.0, np.float32)
    meas = [Measurement(Detection((4, 4, 12, 20), "person", 0.9, 3), 2.1, 0.1)]
    view.publish(
        1.5,
        image=img,
        depth=depth,
        measurements=meas,
        target=0,
        command={"mode": "TRACK", "track_id": 3, "psi_c": 0.1},
        pose=(1.0, 2.0, 1.0, 0.3),
        people=[(3.0, 2.0)],
        safety={"intervention": None},
    )


async def session(port: int, view: LiveView) -> tuple[dict, dict, bytes]:
    uri = f"ws://127.0.0.1:{port}"
    async with websockets.connect(uri, subprotocols=[SUBPROTOCOL], open_timeout=5) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info, channels = None, {}
        async with asyncio.timeout(5):
            while info is None or set(channels) != set(TOPICS):
                msg = json.loads(await ws.recv())
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
        sub = channels["/control"]["id"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": sub}]}))
        data = b""
        async with asyncio.timeout(5):
            while not data:
                await asyncio.sleep(0.05)
                publish(view)
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 1:  # opcode 1: message data
                    data = frame
        return info, channels, data


def test_handshake_channels_and_a_message():
    view = LiveView("127.0.0.1", 0)
    try:
        assert view.port > 0 and view.address == f"ws://127.0.0.1:{view.port}"
        info, channels, data = asyncio.run(session(view.port, view))
    finally:
        view.close()
    assert info["name"] == "depthnet"
    assert channels["/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert channels["/camera/annotations"]["schemaName"] == "foxglove.ImageAnnotations"
    assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/control"]["encoding"] == "json"
    sub_id, log_time = struct.unpack_from("<IQ", data, 1)
    assert sub_id == 7 and log_time == 1_500_000_000
    body = json.loads(data[13:])
    assert body["mode"] == "TRACK" and body["track_id"] == 3


def test_port_in_use_and_bad_address():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        port = s.getsockname()[1]
        with pytest.raises(ViewError, match=f"--view: cannot serve the live view on 127.0.0.1:{port}"):
            LiveView("127.0.0.1", port)
    finally:
        s.close()
    assert parse_view("0.0.0.0:8765") == ("0.0.0.0", 8765)
    for bad in ("8765", "host:", "host:99999", ":80"):
        with pytest.raises(ViewError, match="HOST:PORT"):
            parse_view(bad)


def test_colourised_depth():
    d = np.array([[0.5, 8.0, np.nan, 0.0]], np.float32)
    out = colourise(d)
    assert out.shape == (1, 4, 3) and out.dtype == np.uint8
    assert (out[0, 2] == 0).all() and (out[0, 3] == 0).all()  # no depth: black
    assert not np.array_equal(out[0, 0], out[0, 1])


def test_layout_file_is_the_sdk_layout_of_the_view_topics():
    from pathlib import Path

    from depthnet.view.layout import layout_json

    path = Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json"
    assert path.read_text() == layout_json()  # regenerate: python -m depthnet.view.layout
    text = json.dumps(json.loads(path.read_text()))
    named = set(re.findall(r'"(/[a-z/_]+)"', text))
    assert named <= set(TOPICS) and {"/camera/image", "/camera/annotations", "/scene", "/control"} <= named
