"""Software in the loop over MAVLink: the unchanged ground station flies the simulator on loopback.

`depthnet.sim.mavlink_vehicle.SimVehicle` runs the ``paper`` scenario (120x160 camera) as a
MAVLink vehicle in this process; ``depthnet ground-station`` runs as a subprocess with
``--source http://.../stream.mjpg --boxes udp://... --drone mavlink:tcp:...`` and the depth
decoder of ``--camera depth`` as its model (the true depth, as ``depthnet simulate
depth=oracle``). About 20 s of flight, then the station's normal end lands the vehicle.

Checked: the station flies it in the map frame (odometry at connect), every box line reaches its
frame, the vehicle received setpoints at 20 Hz and never flew faster than max_speed, the landing
ends disarmed, and the closed loop converges as the in-process simulation of the same scenario
does: the steady distance error (the last 8 s) within 0.1 m of it (the issue's goal; measured
0.002 m apart), and under 0.15 m itself.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import pytest

pytest.importorskip("pymavlink")
pytest.importorskip("onnx")

from depthnet.cli import config_dir, main  # noqa: E402
from depthnet.sim.camera_stream import DEPTH_CODE_STEP, write_depth_decoder  # noqa: E402
from depthnet.sim.loop import Simulation  # noqa: E402
from depthnet.sim.mavlink_vehicle import SimVehicle, tail_error  # noqa: E402
from depthnet.sim.vehicle_cli import scenario_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZE = (120, 160)
FLIGHT_FRAMES = 200  # 20 s at 10 fps
STEADY_S = 8.0
AGREEMENT_M = 0.1  # the goal: steady error within 0.1 m of the in-process one


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_ground_station_flies_the_simulator_over_mavlink(tmp_path):
    decoder = write_depth_decoder(tmp_path / "decoder.onnx")
    cfg = scenario_config(config_dir(), "paper", SIZE)
    mav, http, boxes = free_port(), free_port(), free_port(socket.SOCK_DGRAM)
    lines: list[str] = []
    vehicle = SimVehicle(
        cfg,
        mavlink=f"tcpin:127.0.0.1:{mav}",
        http=f"127.0.0.1:{http}",
        boxes=f"udp://127.0.0.1:{boxes}",
        camera="depth",
        log=lines.append,
    )
    vehicle.start()
    ended: list[str] = []
    waiter = threading.Thread(target=lambda: ended.append(vehicle.run()), daemon=True)
    waiter.start()
    cmd = [
        sys.executable, "-m", "depthnet", "ground-station",
        "--model", str(decoder), "--backend", "onnxruntime", "--threads", "1",
        "--source", f"http://127.0.0.1:{http}/stream.mjpg",
        "--boxes", f"udp://127.0.0.1:{boxes}", "--box-wait", "0.1",
        "--drone", f"mavlink:tcp:127.0.0.1:{mav}", "--pitch", "-10",
        "--max-frames", str(FLIGHT_FRAMES),
        "--out", str(tmp_path / "gs.jsonl"), "--summary", str(tmp_path / "gs.json"),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    try:
        gs = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=150)
        waiter.join(15.0)
    finally:
        summary = vehicle.close()
    log = gs.stdout[-3000:] + gs.stderr[-3000:]
    assert gs.returncode == 0, log
    assert ended == ["landed and disarmed"], (ended, lines)
    station = json.loads((tmp_path / "gs.json").read_text())
    live = station["live"]
    assert live["control_frame"] == "map" and "the map frame" in gs.stderr, log
    assert live["box_lines_bad"] == 0 and live["box_lines_late"] == 0
    assert live["box_frames_matched"] >= 0.9 * station["frames_processed"]
    assert station["landed"] and live["exit_action"] == "land"
    # the setpoints streamed at 20 Hz: the adapter's own count (its closing stats line) and what
    # the vehicle received (this busy process timestamps them: a wider margin for its gaps)
    sent = json.loads(gs.stderr.split(": closed; stats ", 1)[1].splitlines()[0])
    assert 18.0 <= sent["setpoint_rate_hz"] <= 21.0 and sent["largest_gap_s"] < 0.25, sent
    assert 17.0 <= summary["setpoint_rate_hz"] <= 21.0 and summary["largest_setpoint_gap_s"] < 0.5, summary
    # the vehicle never flew faster than max_speed, landed and disarmed
    assert summary["max_speed_m_s"] <= 0.5 + 0.02 and summary["landed"] and not summary["armed"], summary
    assert summary["commands"]["land"] >= 1 and summary["commands"]["interval"] >= 4
    # the boxes reached the right frames: the station's estimate agrees with the truth
    estimates = [json.loads(s) for s in (tmp_path / "gs.jsonl").read_text().splitlines()]
    d = [r["control"]["d_xy"] for r in estimates[-50:] if r["control"]["d_xy"] is not None]
    assert len(d) >= 40 and abs(sum(d) / len(d) - 2.0) < 0.15

    # the same scenario in process, on the true depth
    flight = [r for r in vehicle.trace if not r["landing"]]
    duration = round(flight[-1]["t"], 1)
    inproc_cfg = scenario_config(config_dir(), "paper", SIZE)
    inproc_cfg.duration_s = duration
    inproc = tail_error(Simulation(inproc_cfg).run(), 2.0, STEADY_S)
    mavlink = tail_error(flight, 2.0, STEADY_S)
    print(f"steady error over MAVLink {mavlink}, in process {inproc}, flight {duration} s")
    assert mavlink["steady_records"] >= 60 and inproc["steady_records"] >= 60
    assert mavlink["steady_state_error_m"] < 0.15
    assert abs(mavlink["steady_state_error_m"] - inproc["steady_state_error_m"]) <= AGREEMENT_M


def test_the_stream_is_read_by_opencv_frame_by_frame_with_its_boxes(tmp_path):
    """The MJPEG stream as the ground station's source reads it (OpenCV's VideoCapture): frame k
    of the capture is the k-th frame written, the one whose boxes line says ``"frame": k``; the
    depth camera's grey levels are the true depth."""
    cfg = scenario_config(config_dir(), "paper", (96, 128))
    http, boxes = free_port(), free_port(socket.SOCK_DGRAM)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", boxes))
    rx.settimeout(5.0)
    vehicle = SimVehicle(
        cfg, mavlink=f"tcpin:127.0.0.1:{free_port()}", http=f"127.0.0.1:{http}",
        boxes=f"udp://127.0.0.1:{boxes}", camera="depth", fps=20, log=lambda s: None,
    )  # fmt: skip
    vehicle.start()
    try:
        cap = cv2.VideoCapture(f"http://127.0.0.1:{http}/stream.mjpg")
        assert cap.isOpened()
        frames = []
        for _ in range(10):
            ok, image = cap.read()
            assert ok and image.shape == (96, 128, 3)
            frames.append(image)
        cap.release()
        got = [json.loads(rx.recv(65536)) for _ in range(10)]
    finally:
        vehicle.close()
        rx.close()
    assert [g["frame"] for g in got] == list(range(10))
    # the pedestrian is out of view at the start of the paper scenario: no boxes, the room's depth
    assert all(g["boxes"] == [] for g in got)
    depth = frames[-1][..., 0].astype(float) * DEPTH_CODE_STEP
    assert 0.3 < depth.min() and depth.max() < 10.0


def test_command_line_bad_input_and_the_decoder(tmp_path, capsys):
    assert main(["sim-vehicle", "--write-decoder", str(tmp_path / "d.onnx")]) == 0
    import depthnet

    model = depthnet.load(str(tmp_path / "d.onnx"), backend="onnxruntime")
    grey = (50 * __import__("numpy").ones((64, 96, 3))).astype("uint8")
    assert model.predict(grey).mean() == pytest.approx(50 * DEPTH_CODE_STEP, abs=1e-4)
    for argv, needle in (
        (["--scenario", "nosuch"], "--scenario 'nosuch'"),
        (["--http", "0.0.0.0:8090"], "--http: the simulated vehicle serves loopback only"),
        (["--mavlink", "udpin:127.0.0.1:14550"], "--mavlink: expected tcpin"),
        (["--boxes", "udp://10.0.0.1:4000"], "--boxes: the simulated vehicle serves loopback only"),
        (["--fps", "0"], "--fps: must be a positive number"),
    ):
        assert main(["sim-vehicle", *argv]) == 2, argv
        assert needle in capsys.readouterr().err, argv


def test_the_adapter_takes_off_flies_and_lands_the_vehicle_over_udp():
    """The vehicle on the floor, over ``udpout`` (the ground station's ``mavlink:udpin:``, as for
    PX4 SITL): the adapter's --takeoff sequence (odometry, GUIDED, arm, MAV_CMD_NAV_TAKEOFF), a
    map-frame velocity East then North with a CCW yaw rate (ENU in, NED on the wire, ENU back in
    the vehicle's pose), then the landing until disarmed."""
    import math
    import time

    from depthnet.drone import open_drone
    from depthnet.follow.types import VelocityCommand

    port = free_port(socket.SOCK_DGRAM)
    cfg = scenario_config(config_dir(), "paper", (64, 96))
    vehicle = SimVehicle(
        cfg,
        mavlink=f"udpout:127.0.0.1:{port}",
        http=f"127.0.0.1:{free_port()}",
        airborne=False,
        log=lambda s: None,
    )
    vehicle.start()
    # each command is held for 1.5 s (no watchdog hold in between)
    drone = open_drone(f"mavlink:udpin:127.0.0.1:{port}", max_speed=0.5, command_timeout_s=5.0)
    try:
        drone.connect(5.0)
        assert drone.frame == "map" and drone.telemetry().armed is False
        x0, y0, _, yaw0 = drone.telemetry().pose
        assert (x0, y0) == pytest.approx(cfg.drone.start, abs=1e-3)
        drone.takeoff(1.0, timeout_s=20.0)
        assert vehicle.armed and vehicle.drone.z >= 0.9 and vehicle.commands["takeoff"] == 1
        drone.send(VelocityCommand(0.4, 0.0, 0.0, 0.0, "map"))  # East: the simulation's +x
        time.sleep(1.5)
        x1, y1, z1, _ = drone.telemetry().pose
        assert x1 - x0 > 0.3 and abs(y1 - y0) < 0.05 and z1 == pytest.approx(1.0, abs=0.1)
        drone.send(VelocityCommand(0.0, 0.4, 0.0, 0.5, "map"))  # North (+y), turning CCW
        time.sleep(1.5)
        x2, y2, _, yaw2 = drone.telemetry().pose
        assert y2 - y1 > 0.3 and abs(x2 - x1) < 0.1
        assert math.remainder(yaw2 - yaw0, 2 * math.pi) > 0.3  # CCW: the map's yaw grew
        assert vehicle.drone.yaw == pytest.approx(yaw2, abs=0.1)
        drone.land(timeout_s=15.0)
        assert not vehicle.armed and vehicle.drone.z == 0.0 and drone.stats()["land_to_disarm_s"] < 10
    finally:
        drone.close()
        vehicle.close()


def test_the_rgb_camera_is_the_renderer_from_the_vehicle_pose():
    """``camera="rgb"``: the stream's frame is the scenario's render from the drone's pose (the
    world stands still before the first setpoint), up to the JPEG's error."""
    import numpy as np

    cfg = scenario_config(config_dir(), "paper", (96, 128))
    http = free_port()
    vehicle = SimVehicle(
        cfg, mavlink=f"tcpin:127.0.0.1:{free_port()}", http=f"127.0.0.1:{http}", fps=20, log=lambda s: None
    )
    vehicle.start()
    try:
        cap = cv2.VideoCapture(f"http://127.0.0.1:{http}/stream.mjpg")
        ok, image = cap.read()
        cap.release()
    finally:
        vehicle.close()
    assert ok
    rendered, _, _ = Simulation(cfg).view()
    diff = np.abs(image.astype(float) - rendered.astype(float)).mean()
    assert diff < 4.0, diff
