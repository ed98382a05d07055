"""The MAVLink adapter flies ArduCopter SITL (ArduPilot's own flight code; ../shared/sitl/README.md):
skipped unless DEPTHNET_ARDUPILOT_SITL names the ``arducopter`` binary (.ci/run sets it).

One SITL, two flights of tests/sitl_flight.py in child processes: a normal end and a SIGTERM in
mid-flight. Each waits for the link and the EKF, switches to GUIDED, arms (retrying with the
vehicle's reasons logged), takes off to 1.2 m, streams velocity setpoints at 20 Hz asking for
1 m/s while max_speed is 0.5, and lands until the vehicle disarms. Checked: the speed the vehicle
reports (LOCAL_POSITION_NED) after the take-off never exceeds max_speed + 0.1 m/s, the setpoint
rate and its largest gap, and the disarm.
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


def test_flies_arducopter_sitl(tmp_path):
    binary = Path(SITL)
    n = free_instance()
    sitl = subprocess.Popen(
        [str(binary), "--model", "+", "--speedup", "1", "-I", str(n), "--home", HOME,
         "--defaults", str(binary.parent / "copter.parm"), "--wipe"],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    url = f"mavlink:tcp:127.0.0.1:{5760 + 10 * n}"
    try:
        time.sleep(1.0)
        runs = [fly(url, tmp_path, "normal"), fly(url, tmp_path, "sigterm", term_after_flying_s=2.0)]
    finally:
        sitl.terminate()
        sitl.wait(10)
    for (rc, stats, text), want_rc in zip(runs, (0, 143), strict=True):
        assert rc == want_rc, text
        assert "landed and disarmed" in text, text
        assert stats["max_speed_reported_m_s"] <= 0.5 + 0.1, stats
        assert stats["max_speed_reported_m_s"] >= 0.3, stats  # it flew
        assert 18.0 <= stats["setpoint_rate_hz"] <= 21.0 and stats["largest_gap_s"] < 0.25, stats
        assert stats["land_to_disarm_s"] < 30.0 and stats["heartbeats_sent"] > 5
    assert "SIGTERM" in runs[1][2]
