"""The ground station flies through the safety supervisor (--drone): the simulated adapter in
process, and a recording adapter (registered by the test) through the real command line in a
subprocess for the on-exit action at the source's end, on SIGTERM, on Ctrl-C and on an error."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from depthnet.drone.base import DroneAdapter  # noqa: E402
from depthnet.export.exporter import export_onnx  # noqa: E402
from depthnet.models import build_model  # noqa: E402
from depthnet.station.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZE = "48x64"

RECORDER = '''
"""A drone adapter that records every call, one JSON line each, in the file its URL names."""
import json, time
from depthnet.drone.base import DroneAdapter, register
from depthnet.follow.types import Telemetry


@register("rec")
class Recorder(DroneAdapter):
    def __init__(self, url, **options):
        super().__init__(url, **options)
        path, _, query = url.split(":", 1)[1].partition("?")
        opts = dict(kv.split("=") for kv in query.split("&") if kv)
        self.path, self.frames, self.sent = path, 0, 0
        self.fail, self.lose = int(opts.get("fail", 0)), float(opts.get("lose", 0))
        self.t0 = time.monotonic()

    def _log(self, call, **kw):
        with open(self.path, "a") as f:
            f.write(json.dumps({"call": call, **kw}) + "\\n")

    def connect(self, timeout_s=5.0):
        self.t0 = time.monotonic()
        self._log("connect")

    def takeoff(self, altitude_m, timeout_s=60.0):
        self._log("takeoff", altitude=altitude_m)

    def send(self, cmd, command=None):
        self.sent += 1
        self._log("send", vx=cmd.vx, vy=cmd.vy, yaw_rate=cmd.yaw_rate, frame=cmd.frame, hold=cmd.hold)

    def land(self, timeout_s=30.0):
        self._log("land")

    def hover(self):
        self._log("hover")

    def close(self):
        self._log("close")

    def telemetry(self):
        self.frames += 1
        if self.fail and self.frames > self.fail:
            raise RuntimeError("telemetry link broke")
        # ?fail=N: a pose (the map frame: the loop itself reads the telemetry), broken after N calls;
        # ?lose=S: a pose for S seconds after connect, then none (the odometry lost)
        posed = self.fail or (self.lose and time.monotonic() - self.t0 < self.lose)
        return Telemetry(t=time.monotonic(), link_alive=True, pose=(0.0, 0.0, 1.0, 0.0) if posed else None)

    def stats(self):
        return {"setpoints_sent": self.sent}
'''


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("flight") / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


def station(model, tmp_path, *args, **popen):
    """The ground station's command line in a subprocess with the recording adapter registered."""
    (tmp_path / "rec_drone.py").write_text(RECORDER)
    code = (
        f"import sys; sys.path.insert(0, {str(tmp_path)!r}); import rec_drone; "
        "from depthnet.station.cli import main; raise SystemExit(main(sys.argv[1:]))"
    )
    argv = [sys.executable, "-c", code, "--model", str(model), "--source", "synthetic"]
    argv += [
        "--synthetic-size",
        SIZE,
        "--threads",
        "1",
        "--log-every",
        "0",
        "--summary",
        str(tmp_path / "s.json"),
    ]
    argv += ["--out", str(tmp_path / "out.jsonl"), *map(str, args)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **popen)


def calls(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_sim_drone_in_the_loop_map_frame_summary(model, tmp_path):
    out, summary = tmp_path / "out.jsonl", tmp_path / "summary.json"
    argv = ["--model", model, "--source", "synthetic", "--synthetic-size", SIZE, "--max-frames", 4]
    argv += ["--drone", "sim", "--threads", 1, "--log-every", 0, "--out", out, "--summary", summary]
    assert main([str(a) for a in argv]) == 0
    s = json.loads(summary.read_text())
    assert s["landed"] is True and s["setpoints_sent"] > 0 and isinstance(s["interventions"], dict)
    assert s["max_speed_m_s"] <= 0.5 + 1e-6
    assert s["live"]["control_frame"] == "map" and s["live"]["exit_action"] == "land"
    assert s["live"]["adapter"]["setpoints_sent"] == s["setpoints_sent"]  # the adapter's own counters
    lines = [json.loads(t) for t in out.read_text().splitlines()]
    assert all(line["control"]["reference"] == "map" and "safety" in line["control"] for line in lines)
    assert {line["control"]["safety"]["action"] for line in lines} == {"fly"}
    drone = lines[-1]["control"]["safety"]["drone"]  # the vehicle's state, as its telemetry reports it
    assert drone["link_alive"] is True and drone["odometry"] is True


def test_on_exit_at_the_end_hover_and_takeoff(model, tmp_path):
    log = tmp_path / "calls.jsonl"
    # 12 frames: setpoints (20 Hz) are sent between the first frame's command and the end
    args = ("--drone", f"rec:{log}", "--max-frames", 12, "--takeoff", "--takeoff-alt", 1.5)
    p = station(model, tmp_path, *args)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    c = [r["call"] for r in calls(log)]
    assert c[:2] == ["connect", "takeoff"] and calls(log)[1]["altitude"] == 1.5
    assert "send" in c and c[-2:] == ["land", "close"]
    sent = [r for r in calls(log) if r["call"] == "send"]
    flown = [r for r in sent if not r["hold"]]  # before the first frame: holds
    assert flown and all(r["frame"] == "body" for r in flown)  # no pose in the telemetry: the body frame
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["landed"] is True and s["setpoints_sent"] == len(sent)
    log.unlink()
    p = station(model, tmp_path, "--drone", f"rec:{log}", "--max-frames", 2, "--on-exit", "hover")
    p.communicate(timeout=120)
    assert p.returncode == 0 and [r["call"] for r in calls(log)][-2:] == ["hover", "close"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_on_exit_runs_on_a_signal(model, tmp_path, sig):
    log = tmp_path / "calls.jsonl"
    p = station(model, tmp_path, "--drone", f"rec:{log}", "--max-frames", 100000)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and sum(r["call"] == "send" for r in calls(log)) < 5:
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()[1]
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert [r["call"] for r in calls(log)][-2:] == ["land", "close"]
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["end_reason"] == "interrupted" and s["landed"] is True


def test_on_exit_runs_on_an_error_in_the_loop(model, tmp_path):
    log = tmp_path / "calls.jsonl"
    p = station(model, tmp_path, "--drone", f"rec:{log}?fail=3", "--max-frames", 20)
    _, err = p.communicate(timeout=120)
    assert p.returncode != 0 and "telemetry link broke" in err
    assert [r["call"] for r in calls(log)][-2:] == ["land", "close"]


def test_a_lost_odometry_holds_the_drone_then_lands_it(model, tmp_path):
    """The map frame's pose gone mid-flight (the EKF lost its position): the station goes on, the
    supervisor holds at once and lands after --link-land-s; the lines and the summary say why."""
    log = tmp_path / "calls.jsonl"
    p = station(model, tmp_path, "--drone", f"rec:{log}?lose=2", "--link-land-s", 1.0, "--max-frames", 100000)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not any(r["call"] == "land" for r in calls(log)):
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()[1]  # still running: no crash on a missing pose
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    c = calls(log)
    names = [r["call"] for r in c]
    assert names.count("land") == 1 and names[-1] == "close" and "hover" not in names
    land = names.index("land")
    sent = [r for r in c[:land] if r["call"] == "send"]
    assert any(r["frame"] == "map" and not r["hold"] for r in sent)  # flew while posed
    assert sent[-1]["hold"] and "send" not in names[land:]  # held up to the landing, nothing after
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["landed"] is True and s["live"]["exit_action"] == "land"
    assert s["interventions"]["odometry_lost_hold"] >= 1 and s["interventions"]["odometry_lost_land"] == 1
    lines = [json.loads(t) for t in (tmp_path / "out.jsonl").read_text().splitlines()]
    lost = [ln for ln in lines if "odometry_lost_hold" in ln["control"]["safety"]["interventions"]]
    assert lost and all(ln["control"]["safety"]["action"] == "hold" and ln["control"]["hold"] for ln in lost)
    assert all(ln["control"]["safety"]["drone"]["odometry"] is False for ln in lost)
    assert "Traceback" not in err and "no odometry" in err


def test_flight_options_are_checked(model, tmp_path, capsys):
    base = ["--model", str(model), "--source", "synthetic", "--max-frames", "1"]
    assert main([*base, "--takeoff"]) == 2
    assert "--takeoff and --on-exit need --drone" in capsys.readouterr().err
    assert main([*base, "--drone", "tello://127.0.0.1", "--on-exit", "hover"]) == 2
    assert "Tello has no hold mode" in capsys.readouterr().err
    assert main([*base, "--drone", "warp://x"]) == 2
    assert "unknown drone scheme 'warp'" in capsys.readouterr().err


def test_the_adapter_guard_holds_the_supervisor_bounds():
    """``--max-speed`` / ``--max-yaw-rate`` reach the adapter's own clamp, not only the supervisor."""
    import math

    from depthnet.follow.types import VelocityCommand
    from depthnet.station.cli import build_parser
    from depthnet.station.options import open_flight

    args = build_parser().parse_args(
        ["--model", "m.onnx", "--source", "synthetic", "--max-speed", "0.3", "--max-yaw-rate", "20"]
    )
    flight = open_flight(args, "sim")
    try:
        assert flight.adapter.max_speed == pytest.approx(0.3)
        assert flight.adapter.max_yaw_rate == pytest.approx(math.radians(20.0))
        fast = flight.adapter.clamp(VelocityCommand(2.0, 0.0, 0.0, 3.0, "map"))
        assert fast.speed == pytest.approx(0.3) and fast.yaw_rate == pytest.approx(math.radians(20.0))
    finally:
        flight.adapter.close()


class Flaky(DroneAdapter):
    """An in-process adapter in the map frame whose telemetry raises from read ``fail_from`` to
    ``fail_until`` (None: for good); it records its calls."""

    def __init__(self, fail_from: int, fail_until: int | None = None, land_s: float = 0.0, **options):
        super().__init__("flaky", **options)
        self.fail_from, self.fail_until, self.reads, self.land_s = fail_from, fail_until, 0, land_s
        self.calls: list[tuple[float, str]] = []

    def connect(self, timeout_s=5.0):
        self.calls.append((time.monotonic(), "connect"))

    def send(self, cmd, command=None):
        self.calls.append((time.monotonic(), "send"))

    def hold(self):
        self.calls.append((time.monotonic(), "hold"))

    def land(self, timeout_s=30.0):
        self.calls.append((time.monotonic(), "land"))
        time.sleep(self.land_s)  # a vehicle that takes its time to land and disarm

    def close(self):
        self.calls.append((time.monotonic(), "close"))

    def telemetry(self):
        from depthnet.follow.types import Telemetry

        self.reads += 1
        if self.reads > self.fail_from and (self.fail_until is None or self.reads <= self.fail_until):
            raise RuntimeError("telemetry link broke")
        return Telemetry(t=time.monotonic(), link_alive=True, pose=(0.0, 0.0, 1.0, 0.0))

    def names(self) -> list[str]:
        return [c for _, c in self.calls]


def fly_frames(flight, seconds: float) -> None:
    """Start the flight on its first frame, then frames at 10 Hz as the live loop gives them: a
    command 1 m ahead (East, map frame)."""
    from depthnet.follow.controller import Command

    flight.connect()
    end = time.monotonic() + seconds
    while time.monotonic() < end and not flight.landed:
        cmd = Command(t=time.monotonic(), mode="TRACK", psi_c=0.0, p_c=(1.0, 0.0))
        flight.on_frame(cmd, (0.0, 0.0, 0.0), None, 100.0, 0.0)
        if flight.thread is None:
            flight.start()
        time.sleep(0.1)


def test_failing_setpoints_hold_the_vehicle_then_land_it(caplog):
    """The setpoints failing for good (an exception in the sender thread) while the frames still
    come: the vehicle is held at once, not left streaming its last velocity, and landed after
    link_land_s; the failures are counted and logged once a second, not at the setpoint rate."""
    from depthnet.follow.safety import SafetyConfig
    from depthnet.station.flight import Flight

    adapter = Flaky(fail_from=20, setpoint_hz=20.0)
    flight = Flight(adapter, SafetyConfig(link_land_s=1.5))
    with caplog.at_level("ERROR", logger="depthnet.station.flight"):
        fly_frames(flight, 4.0)
        flight.thread.join(5.0)
    assert not flight.thread.is_alive() and flight.landed and flight.exit_action == "land"
    names = adapter.names()
    first_hold = names.index("hold")
    assert names[1:first_hold].count("send") >= 3 and "send" not in names[first_hold:]
    assert names[-1] == "land" and names.count("land") == 1
    holds = [t for t, c in adapter.calls if c == "hold"]
    assert adapter.calls[-1][0] - holds[0] == pytest.approx(1.5, abs=0.25) and len(holds) >= 20
    stats = flight.stats()
    assert stats["setpoint_failures"] == len(holds) + 1 and stats["landed"]
    logged = [r.getMessage() for r in caplog.records if "setpoint failed" in r.getMessage()]
    assert 2 <= len(logged) <= 3 and "telemetry link broke" in logged[0] and "landing" in logged[-1]
    flight.finish("end")
    assert adapter.names().count("land") == 1  # finish does not land it again


def test_setpoints_that_fail_for_a_moment_hold_then_fly_on():
    from depthnet.follow.safety import SafetyConfig
    from depthnet.station.flight import Flight

    adapter = Flaky(fail_from=20, fail_until=40, setpoint_hz=20.0)
    flight = Flight(adapter, SafetyConfig(link_land_s=1.5))
    fly_frames(flight, 3.0)
    flight.finish("end")
    names = adapter.names()
    first, last = names.index("hold"), len(names) - 1 - names[::-1].index("hold")
    assert "send" not in names[first:last] and names[last:].count("send") >= 10
    assert names[-2:] == ["land", "close"] and names.count("land") == 1  # landed by finish (--on-exit land)
    assert 5 <= flight.stats()["setpoint_failures"] <= 20


def test_a_second_ctrl_c_while_finish_waits_for_a_landing_still_closes_the_adapter():
    """The sender thread is landing (failing setpoints: land after link_land_s), a slow landing;
    the run ends and `finish` waits for it; a Ctrl-C meanwhile goes through, the adapter closed."""
    import signal as sig

    from depthnet.follow.safety import SafetyConfig
    from depthnet.station.flight import Flight

    adapter = Flaky(fail_from=6, land_s=20.0, setpoint_hz=20.0)
    flight = Flight(adapter, SafetyConfig(frame_timeout_s=0.3, link_land_s=0.3))
    fly_frames(flight, 0.2)
    end = time.monotonic() + 5.0
    while not flight.landing and time.monotonic() < end:
        time.sleep(0.05)
    assert flight.landing and not flight.landed

    def interrupt(*_):
        raise KeyboardInterrupt

    old = sig.signal(sig.SIGALRM, interrupt)
    sig.setitimer(sig.ITIMER_REAL, 0.5)
    try:
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            flight.finish("end")
        assert time.monotonic() - t0 < 2.0  # did not wait the landing out
    finally:
        sig.setitimer(sig.ITIMER_REAL, 0)
        sig.signal(sig.SIGALRM, old)
    assert adapter.names()[-1] == "close" and adapter.names().count("land") == 1
