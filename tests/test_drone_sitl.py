"""The ground station and the MAVLink adapter fly ArduCopter SITL (ArduPilot's own flight code,
Copter 4.7.0-dev built from its source): skipped unless DEPTHNET_ARDUPILOT_SITL names the ``arducopter`` binary
(.ci/run sets it).

One SITL for the module. `test_ground_station_flies_arducopter_sitl`: ``depthnet ground-station
--drone mavlink:tcp:... --takeoff --setpoint-hz 20`` as a subprocess, twice (a normal end, and a
SIGTERM in mid-flight), on a still frame played at 10 fps whose box file puts a person 5 m ahead
and to the right: the controller commands the approach and the turn, the supervisor caps them at
0.5 m/s and 45 deg/s. Each run waits for the link and the EKF, switches to GUIDED, arms (retrying
with the vehicle's reasons logged), takes off to --takeoff-alt, streams setpoints at 20 Hz, and
on exit lands until the vehicle disarms. Checked from the run's log (the adapter's stats line)
and summary: the speed the vehicle reports (LOCAL_POSITION_NED) after the take-off never exceeds
max_speed + 0.1 m/s, the setpoint rate and its largest gap, the disarm.
`test_flies_arducopter_sitl`: the adapter alone (tests/sitl_flight.py) asking for 1 m/s: its own
clamp holds it to max_speed. `test_a_frozen_link_holds_then_lands_arducopter_sitl`: SITL stopped
(SIGSTOP) for 8 s in mid-flight: the ground station's hold, its landing, the vehicle's disarm.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("pymavlink")

SITL = os.environ.get("DEPTHNET_ARDUPILOT_SITL")
ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(
    not SITL, reason="DEPTHNET_ARDUPILOT_SITL (the arducopter SITL binary) not set"
)
HOME = "-35.363261,149.165230,584,353"


def free_instance() -> int:
    """An instance number whose MAVLink port (5760 + 10 N, bound on every interface) is free."""
    for n in [*range(20 + os.getpid() % 30, 60), *range(20, 60)]:
        with socket.socket() as s:
            try:
                s.bind(("0.0.0.0", 5760 + 10 * n))
            except OSError:
                continue
            return n
    pytest.skip("no free SITL instance port")


def fly(
    url: str, tmp_path: Path, name: str, term_after_flying_s: float | None = None
) -> tuple[int, dict, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, str(ROOT / "tests" / "sitl_flight.py"), url, "--fly-s", "4"]
    log = tmp_path / f"{name}.log"
    with open(log, "w") as out:
        child = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
        try:
            if term_after_flying_s is not None:
                end = time.monotonic() + 150
                while "FLYING" not in log.read_text() and time.monotonic() < end and child.poll() is None:
                    time.sleep(0.2)
                time.sleep(term_after_flying_s)
                child.send_signal(signal.SIGTERM)
            rc = child.wait(180)
        finally:
            if child.poll() is None:
                child.kill()
    text = log.read_text()
    print(f"---- {name}\n{text}")
    last = text.strip().splitlines()[-1] if text.strip() else "{}"
    return rc, json.loads(last) if last.startswith("{") else {}, text


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    """One ArduCopter SITL for the module's flights: (its MAVLink URL, its process)."""
    binary = Path(SITL)
    n = free_instance()
    cwd = tmp_path_factory.mktemp("sitl")
    sitl = subprocess.Popen(
        [str(binary), "--model", "+", "--speedup", "1", "-I", str(n), "--home", HOME,
         "--defaults", str(binary.parent / "copter.parm"), "--wipe"],
        cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    time.sleep(1.0)
    try:
        yield f"mavlink:tcp:127.0.0.1:{5760 + 10 * n}", sitl
    finally:
        sitl.send_signal(signal.SIGCONT)  # a test that froze it
        sitl.terminate()
        sitl.wait(10)


@pytest.fixture(scope="module")
def sitl_url(sitl):
    return sitl[0]


STILL = (64, 96)  # the still frame: grey level 125, i.e. 4.9 m in the depth code's decoder
BOX = {"x1": 60.0, "y1": 10.0, "x2": 80.0, "y2": 60.0, "label": "person", "score": 0.9}


def station_inputs(tmp_path: Path, frames: int) -> tuple[Path, Path, Path]:
    """(model, frame folder, box file): the depth-code decoder (depthnet.sim.camera_stream), a
    still frame ``frames`` times, the same person box on each."""
    import cv2
    import numpy as np

    from depthnet.sim.camera_stream import write_depth_decoder

    model = write_depth_decoder(tmp_path / "decoder.onnx")
    folder = tmp_path / "frames"
    folder.mkdir()
    image = np.full((*STILL, 3), 125, np.uint8)
    for i in range(frames):
        cv2.imwrite(str(folder / f"{i:04d}.png"), image)
    boxes = tmp_path / "boxes.jsonl"
    boxes.write_text("".join(json.dumps({"frame": i, "boxes": [BOX]}) + "\n" for i in range(frames)))
    return model, folder, boxes


def ground_station(
    url: str,
    tmp_path: Path,
    name: str,
    frames: int,
    term_after_flying_s: float | None = None,
    *extra: str,
    after_takeoff=None,
) -> tuple[int, dict, dict, str, float | None]:
    """One ``depthnet ground-station --takeoff`` run: (exit status, summary, the adapter's stats
    from its closing log line, the log, seconds from the SIGTERM to the exit). ``extra``: more
    options; ``after_takeoff(log_path)``: called once the take-off is done."""
    (tmp_path / name).mkdir()
    model, folder, boxes = station_inputs(tmp_path / name, frames)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [
        sys.executable, "-m", "depthnet", "ground-station",
        "--model", str(model), "--backend", "onnxruntime", "--threads", "1",
        "--source", str(folder), "--realtime", "--fps", "10", "--boxes", str(boxes),
        "--drone", url, "--takeoff", "--takeoff-alt", "1.2", "--setpoint-hz", "20", "--max-speed", "0.5",
        "--out", str(tmp_path / name / "gs.jsonl"), "--summary", str(tmp_path / name / "gs.json"),
        *extra,
    ]  # fmt: skip
    log = tmp_path / name / "gs.log"
    term_to_exit = None
    with open(log, "w") as out:
        child = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
        try:
            if term_after_flying_s is not None or after_takeoff is not None:
                end = time.monotonic() + 180
                while " m, took " not in log.read_text() and time.monotonic() < end and child.poll() is None:
                    time.sleep(0.2)
            if after_takeoff is not None:
                after_takeoff(log)
            if term_after_flying_s is not None:
                time.sleep(term_after_flying_s)
                child.send_signal(signal.SIGTERM)
                sent = time.monotonic()
            rc = child.wait(240)
            if term_after_flying_s is not None:
                term_to_exit = time.monotonic() - sent
        finally:
            if child.poll() is None:
                child.kill()
    text = log.read_text()
    print(f"---- {name}\n{text[-6000:]}")
    stats_lines = [ln for ln in text.splitlines() if ": closed; stats {" in ln]
    stats = json.loads(stats_lines[-1].split(": closed; stats ", 1)[1]) if stats_lines else {}
    summary_path = tmp_path / name / "gs.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    return rc, summary, stats, text, term_to_exit


def test_ground_station_flies_arducopter_sitl(sitl_url, tmp_path):
    runs = [
        ground_station(sitl_url, tmp_path, "normal", frames=100),
        ground_station(sitl_url, tmp_path, "sigterm", frames=600, term_after_flying_s=4.0),
    ]
    for rc, summary, stats, text, _ in runs:  # SIGTERM ends the run as its source's end does
        assert rc == 0, text[-4000:]
        for step in (
            "waiting for LOCAL_POSITION_NED",
            "mode GUIDED",
            "armed after",
            " m, took ",
            "landed and disarmed",
        ):
            assert step in text, step
        for line in text.splitlines():  # a refusal is logged with the vehicle's reasons
            if "arming refused" in line:
                assert "no reason given" not in line, line
        assert stats["max_speed_reported_m_s"] <= 0.5 + 0.1, stats
        assert stats["max_speed_reported_m_s"] >= 0.3, stats  # it flew
        assert 18.0 <= stats["setpoint_rate_hz"] <= 21.0 and stats["largest_gap_s"] < 0.25, stats
        assert stats["land_to_disarm_s"] < 30.0 and stats["heartbeats_sent"] > 5
        if summary:
            assert summary["landed"] and summary["live"]["exit_action"] == "land"
            assert summary["live"]["interventions"].get("speed_limit", 0) > 0
            # the EKF came up during the take-off's wait at the latest: the controller flies the map frame
            assert summary["live"]["control_frame"] == "map", summary["live"]
            assert summary["live"]["adapter"]["setpoints_sent"] == stats["setpoints_sent"]
        print(f"measured: {json.dumps(stats)}")
    assert "(interrupted)" in runs[1][3] and "(interrupted)" not in runs[0][3]
    print(f"SIGTERM -> exit {runs[1][4]:.1f} s")
    assert runs[1][4] is not None and runs[1][4] < 30.0


def test_flies_arducopter_sitl(sitl_url, tmp_path):
    url = sitl_url
    runs = [fly(url, tmp_path, "normal"), fly(url, tmp_path, "sigterm", term_after_flying_s=2.0)]
    for (rc, stats, text), want_rc in zip(runs, (0, 143), strict=True):
        assert rc == want_rc, text
        assert "landed and disarmed" in text, text
        assert stats["max_speed_reported_m_s"] <= 0.5 + 0.1, stats
        assert stats["max_speed_reported_m_s"] >= 0.3, stats  # it flew
        assert 18.0 <= stats["setpoint_rate_hz"] <= 21.0 and stats["largest_gap_s"] < 0.25, stats
        assert stats["land_to_disarm_s"] < 30.0 and stats["heartbeats_sent"] > 5
    assert "SIGTERM" in runs[1][2]


def test_a_frozen_link_holds_then_lands_arducopter_sitl(sitl, tmp_path):
    """The vehicle's link freezes in mid-flight (SITL stopped with SIGSTOP for 8 s: no heartbeat,
    no odometry, nothing it is sent is read): the ground station logs the link lost, its
    supervisor holds and, --link-land-s (3 s) later, lands; the landing reaches the vehicle once
    the link is back, and ArduCopter lands until it disarms."""
    url, proc = sitl
    frozen = {}

    def freeze(log: Path) -> None:
        time.sleep(2.0)  # flying towards the person
        proc.send_signal(signal.SIGSTOP)
        frozen["at"] = time.monotonic()
        time.sleep(8.0)
        proc.send_signal(signal.SIGCONT)

    rc, summary, stats, text, _ = ground_station(
        url, tmp_path, "frozen", 400, None, "--link-land-s", "3", after_takeoff=freeze
    )
    assert rc == 0, text[-4000:]
    assert frozen and "link lost: no HEARTBEAT" in text and "link back after" in text
    assert "odometry_lost_hold" in text and "odometry_lost_land" in text
    assert "landed and disarmed" in text and stats["link_losses"] == 1
    assert summary["landed"] and summary["live"]["interventions"]["odometry_lost_land"] == 1
    print(f"measured: {json.dumps(stats)}")
