"""The ground station's tracker, flight record and live view through its real command line:
track ids in the JSON lines and the record; the record read back with the mcap library (topics,
counts, capture stamps, 32FC1 depth) and replayed with `depthnet replay` (commands equal with the
same settings, in the body frame and with the simulated drone's odometry; not with another
gain); a record complete after SIGTERM; the live view's channels seen by a WebSocket client on
127.0.0.1 while the station runs; an unwritable record path, a port in use, a bad --target:
errors before the run."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("mcap_ros2")
pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from depthnet.export.exporter import export_onnx  # noqa: E402
from depthnet.models import build_model  # noqa: E402
from depthnet.record.reader import read_record  # noqa: E402
from depthnet.record.replay import main as replay_main  # noqa: E402
from depthnet.record.replay import parse_overrides, replay  # noqa: E402
from depthnet.record.writer import TOPICS  # noqa: E402
from depthnet.station.cli import main  # noqa: E402
from depthnet.view.server import TOPICS as VIEW_TOPICS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZE = "48x64"
FRAMES = 12
SUBPROTOCOL = "foxglove.sdk.v1"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("station_record") / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


def base(model, tmp_path, *extra) -> list[str]:
    argv = ["--model", model, "--source", "synthetic", "--synthetic-size", SIZE, "--threads", 1]
    argv += ["--log-every", 0, "--out", tmp_path / "out.jsonl", "--summary", tmp_path / "s.json"]
    return [str(a) for a in (*argv, *extra)]


def lines(tmp_path: Path) -> list[dict]:
    return [json.loads(t) for t in (tmp_path / "out.jsonl").read_text().splitlines()]


def subprocess_station(model, tmp_path, *extra) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [sys.executable, "-m", "depthnet", "ground-station", *base(model, tmp_path, *extra)]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.parametrize("drone", ["none", "sim"])
def test_record_reads_back_and_replays_equal(model, tmp_path, drone):
    path = tmp_path / "run.mcap"
    argv = base(model, tmp_path, "--max-frames", FRAMES, "--control", "--drone", drone, "--record", path)
    assert main(argv) == 0
    out = lines(tmp_path)
    assert len(out) == FRAMES
    ids = {b["track_id"] for line in out for b in line["boxes"] if "track_id" in b}
    assert ids  # the tracker's ids in the JSON lines
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        info = reader.get_summary()
        topics = {c.topic: c for c in info.channels.values()}
        counts = {t: info.statistics.channel_message_counts.get(c.id, 0) for t, c in topics.items()}
        poses = FRAMES if drone == "sim" else 0  # without a drone there is no pose to record
        assert counts == {t: (poses if t == "/drone/pose" else FRAMES) for t in TOPICS if t in topics}
        assert set(topics) >= set(TOPICS) - {"/drone/pose"}
        stamps, rec_ids = [], set()
        for _, channel, message, msg in reader.iter_decoded_messages(topics=["/depth/image", "/detections"]):
            sec = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            assert message.log_time == message.publish_time and abs(message.log_time * 1e-9 - sec) < 1e-6
            if channel.topic == "/depth/image":
                assert msg.encoding == "32FC1" and (msg.height, msg.width) == (48, 64)
                stamps.append(message.log_time)
            else:
                rec_ids |= {int(d.id) for d in msg.detections if d.id}
    assert rec_ids == ids  # the same track ids in the record
    assert np.all(np.diff(stamps) > 0) and abs(stamps[0] * 1e-9 - time.time()) < 600  # capture times
    rec = read_record(path)
    assert rec.run["kind"] == "ground-station" and rec.run["tracker"]["track_buffer"] == 30
    assert rec.run["controller"]["follow_ids"] is True and rec.run["controller"]["target"] == "nearest"
    assert rec.summary["frames_processed"] == FRAMES and rec.summary["end_reason"]
    same, commands = replay(rec)
    assert same["commands_equal"] is True and same["commands_compared"] == FRAMES
    assert [c["mode"] for c in commands] == [line["control"]["mode"] for line in out]
    other, _ = replay(rec, parse_overrides(["controller.k_p=0.5"]))
    assert other["commands_equal"] is False
    assert replay_main([str(path), "--out", str(tmp_path / "r")]) == 0
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["commands_equal"] is True


def test_target_policy_and_tracker_off(model, tmp_path):
    argv = base(model, tmp_path, "--max-frames", 6, "--control", "--target", "largest")
    assert main(argv) == 0
    for line in lines(tmp_path):
        c = line["control"]
        if c["mode"] == "TRACK" and c["target"] is not None and c["switched"]:
            areas = [(b["box"][2] - b["box"][0]) * (b["box"][3] - b["box"][1]) for b in line["boxes"]]
            tracked = [a for a, b in zip(areas, line["boxes"]) if "track_id" in b]
            assert areas[c["target"]] == max(tracked)
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["live"]["identity_switches"] == 0 and s["live"]["tracks_confirmed"] >= 1
    assert main(base(model, tmp_path, "--max-frames", 3, "--tracker", "off")) == 0
    assert all("track_id" not in b for line in lines(tmp_path) for b in line["boxes"])


def test_bad_record_view_and_target_are_errors_before_the_run(model, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(base(model, tmp_path, "--record", blocker / "run.mcap")) == 2
    assert "--record" in capsys.readouterr().err
    assert main(base(model, tmp_path, "--record", tmp_path / "run.bag")) == 2
    assert ".mcap" in capsys.readouterr().err
    assert main(base(model, tmp_path, "--view", "8765")) == 2
    assert "--view: expected HOST:PORT" in capsys.readouterr().err
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        port = s.getsockname()[1]
        assert (
            main(base(model, tmp_path, "--view", f"127.0.0.1:{port}", "--record", tmp_path / "r.mcap")) == 2
        )
    finally:
        s.close()
    assert f"--view: cannot serve the live view on 127.0.0.1:{port}" in capsys.readouterr().err
    assert not (tmp_path / "out.jsonl").exists() and not (tmp_path / "r.mcap").exists()
    for bad, msg in (
        (["--target", "tallest"], "--target"),
        (["--control", "--target", "id=2", "--tracker", "off"], "tracker"),
    ):
        with pytest.raises(SystemExit) as err:
            main(base(model, tmp_path, *bad))
        assert err.value.code == 2 and msg in capsys.readouterr().err


def test_record_is_complete_after_sigterm(model, tmp_path):
    path = tmp_path / "run.mcap"
    p = subprocess_station(model, tmp_path, "--max-frames", 100000, "--control", "--record", path)
    out = tmp_path / "out.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and (not out.exists() or len(out.read_text().splitlines()) < 5):
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()[1][-2000:]
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err[-2000:]
    rec = read_record(path, images=False)
    assert rec.summary["end_reason"] == "interrupted"
    assert rec.summary["frames_processed"] >= 5 and len(rec.steps) == rec.counts["/depth/image"] >= 5
    assert replay(read_record(path))[0]["commands_equal"] is True


async def _watch(port: int) -> tuple[dict, dict]:
    """The advertised channels, and one /control message body, as a Foxglove client sees them."""
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10
    ) as ws:
        channels: dict = {}
        async with asyncio.timeout(20):
            while set(channels) != set(VIEW_TOPICS):
                msg = json.loads(await ws.recv())
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            subs = [{"id": 1, "channelId": channels["/control"]["id"]}]
            subs.append({"id": 2, "channelId": channels["/camera/annotations"]["id"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            got: dict = {}
            while len(got) < 2:
                frame = await ws.recv()
                if isinstance(frame, bytes) and frame[0] == 1:  # opcode 1: message data
                    got[int.from_bytes(frame[1:5], "little")] = frame[13:]
    return channels, json.loads(got[1])


def test_live_view_channels_while_the_station_runs(model, tmp_path):
    log = tmp_path / "gs.log"
    p = subprocess_station(
        model, tmp_path, "--max-frames", 100000, "--control", "--view", "127.0.0.1:0", "--log", log
    )
    try:
        deadline, port = time.monotonic() + 90, None
        while time.monotonic() < deadline and port is None and p.poll() is None:
            found = re.search(
                r"live view on ws://127\.0\.0\.1:(\d+)", log.read_text() if log.exists() else ""
            )
            port = int(found.group(1)) if found else None
            time.sleep(0.2)
        assert port, p.communicate(timeout=30)[1][-2000:]
        channels, control = asyncio.run(_watch(port))
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err[-2000:]
    assert channels["/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert channels["/camera/annotations"]["schemaName"] == "foxglove.ImageAnnotations"
    assert control["mode"] in ("SEARCH", "TRACK") and "track_id" in control


def test_a_signal_during_a_record_step_waits_for_the_step():
    from depthnet.record.session import deferred_interrupts

    done = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler would have run here
            done.append("step written")
    assert done == ["step written"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
