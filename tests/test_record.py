"""Flight records (depthnet.record): a simulated run written to MCAP, read back with the mcap
library (topics, counts, timestamps, the 32FC1 depth exact), replayed (commands equal with the
same settings, not with another gain), finished after SIGTERM, refused before the run when the
path cannot be written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from depthnet.record.reader import read_record
from depthnet.record.replay import main as replay_main
from depthnet.record.replay import parse_overrides, replay
from depthnet.record.writer import TOPICS, RecordError, open_record
from depthnet.sim.cli import simulate
from depthnet.sim.loop import SimConfig

ROOT = Path(__file__).resolve().parents[1]
STEPS = 25


def crossing(duration: float = STEPS * 0.1) -> SimConfig:
    return SimConfig.from_dict(
        {
            "name": "crossing",
            "duration_s": duration,
            "image_size": [48, 64],
            "pedestrian": {"start": [5.5, 2.5]},
            "people": [{"start": [4.6, 1.6], "speed": 0.8, "waypoints": [[4.6, 3.6]], "loop": True}],
            "boxes": {"jitter": 0.03, "false_positives": 0.3, "score_sigma": 0.1, "min_visible": 0.35},
            "detection": {"drop_prob": 0.1},
        }
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    depths: list[np.ndarray] = []

    class Keep:
        def observe(self, sim, rec, step):
            depths.append(np.array(step["depth"], dtype=np.float32))

    from depthnet.sim import loop

    orig = loop.Simulation.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        self.observers.append(Keep())

    loop.Simulation.__init__ = init
    try:
        summary = simulate(crossing(), out, figures=False, echo=lambda s: None, record=str(out / "run.mcap"))
    finally:
        loop.Simulation.__init__ = orig
    return out / "run.mcap", summary, depths


def test_record_reads_back_with_mcap(recorded):
    path, summary, depths = recorded
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        info = reader.get_summary()
        topics = {c.topic: c for c in info.channels.values()}
        assert set(topics) == set(TOPICS)
        schemas = {topics[t].topic: info.schemas[topics[t].schema_id].name for t in topics}
        assert schemas["/depth/image"] == "sensor_msgs/msg/Image"
        assert schemas["/detections"] == "vision_msgs/msg/Detection2DArray"
        counts = info.statistics.channel_message_counts
        for topic, ch in topics.items():
            assert counts[ch.id] == STEPS, topic
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(meta["depthnet.summary"]["summary"])["steps"] == STEPS
        stamps, depth_n, ids = [], 0, set()
        for _, channel, message, msg in reader.iter_decoded_messages(topics=["/depth/image", "/detections"]):
            if channel.topic == "/depth/image":
                assert msg.encoding == "32FC1" and msg.step == 4 * msg.width
                got = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(msg.height, msg.width)
                assert np.array_equal(got, depths[depth_n])  # lossless
                sec = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                assert message.log_time == message.publish_time
                assert abs(message.log_time * 1e-9 - sec) < 1e-9
                stamps.append(message.log_time)
                depth_n += 1
            else:
                ids |= {d.id for d in msg.detections if d.id}
    assert depth_n == STEPS
    assert np.allclose(np.diff(stamps), 0.1e9, atol=2)  # capture times: 0.1 s of simulated time apart
    assert stamps[0] == 0
    assert ids  # track ids on the boxes
    assert summary["record"] == str(path)


def test_replay_commands_equal_and_not_with_another_gain(recorded, tmp_path):
    path, summary, _ = recorded
    rec = read_record(path)
    assert rec.run["kind"] == "simulate" and rec.run["camera"]["focal"] > 0
    assert len(rec.steps) == STEPS and rec.counts["/command"] == STEPS
    same, _ = replay(rec)
    assert same["commands_equal"] is True and same["commands_compared"] == STEPS
    assert same["commands_max_diff"] <= 1e-6
    assert same["lost_episodes"] == summary["lost_episodes"]
    assert same["mode_switches"] == summary["mode_switches"]
    other, _ = replay(rec, parse_overrides(["controller.k_p=0.5"]))
    assert other["commands_equal"] is False and other["command_mismatches"] > 0
    # the command line: DIR/summary.json
    assert replay_main([str(path), "--out", str(tmp_path / "r"), "controller.k_psi=1.0"]) == 0
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["commands_equal"] is True
    assert replay_main([str(path), "--out", str(tmp_path / "r2"), "gains.k=1"]) == 2
    assert replay_main([str(tmp_path / "missing.mcap")]) == 2


def test_unwritable_record_is_an_error_before_the_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordError, match="record"):
        open_record(blocker / "run.mcap", {})
    with pytest.raises(RecordError, match=r"\.mcap"):
        open_record(tmp_path / "run.bag", {})
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-m", "depthnet", "simulate", "sim=crossing", f"record={blocker}/run.mcap",
         f"out_dir={tmp_path / 'o'}", "figures=false", "sim.image_size=[32,48]"],
        capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr[-2000:]
    assert "record" in out.stderr and "Traceback" not in out.stderr
    assert (
        not (tmp_path / "o" / "trace.jsonl").exists() or (tmp_path / "o" / "trace.jsonl").stat().st_size == 0
    )


def test_record_is_complete_after_sigterm(tmp_path):
    path = tmp_path / "run.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "depthnet", "simulate", "sim=crossing", f"record={path}",
         f"out_dir={tmp_path / 'o'}", "figures=false", "sim.image_size=[32,48]", "sim.duration_s=600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path,
    )  # fmt: skip
    trace = tmp_path / "o" / "trace.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and (not trace.exists() or trace.stat().st_size < 2000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    rec = read_record(path, images=False)
    assert rec.summary["interrupted"] is True and rec.summary["steps"] >= 5
    assert len(rec.steps) == rec.counts["/depth/image"] >= 5
