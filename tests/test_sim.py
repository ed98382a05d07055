"""The closed-loop simulation (`depthnet simulate`): world, dynamics, loop, summary, hydra task.

Runs compose the real configs/simulate.yaml (hydra's compose API, one through a tiny
``hydra.main`` wrapper) at a small render size (96x128, the paper's focal scaled with the width).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from depthnet.follow.types import Detection
from depthnet.sim import (
    SUMMARY_KEYS,
    DisturbanceConfig,
    Drone,
    DroneConfig,
    PedestrianConfig,
    PedestrianPath,
    SimConfig,
    Simulation,
)
from depthnet.sim.drone import Disturbance
from depthnet.sim.loop import floor_range

hydra = pytest.importorskip("hydra")
from hydra import compose, initialize_config_dir  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SMALL = ["sim.image_size=[96,128]"]


def compose_cfg(overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose("simulate", overrides=list(overrides))


def simulate(tmp_path: Path, *overrides: str, figures: bool = False):
    """Run `depthnet.sim.cli.main` on the composed config; returns (summary, trace)."""
    from depthnet.sim.cli import main

    out = tmp_path / "run"
    cfg = compose_cfg([*SMALL, f"out_dir={out}", f"figures={str(figures).lower()}", *overrides])
    summary = main(cfg)
    assert json.loads((out / "summary.json").read_text()) == summary
    trace = [json.loads(line) for line in (out / "trace.jsonl").read_text().splitlines()]
    return summary, trace


def after(trace, t0):
    return [r for r in trace if r["t"] >= t0]


# ----------------------------------------------------------------------------- the loop
def test_standing_pedestrian_acquired_from_out_of_view_and_held_at_2m(tmp_path):
    summary, trace = simulate(tmp_path, figures=True)
    assert set(SUMMARY_KEYS) <= set(summary)
    first = trace[0]
    assert first["mode"] == "SEARCH" and first["truth_box"] is None  # out of view at the start
    assert abs(first["true_bearing_deg"]) > 30.0
    assert summary["time_to_acquire_s"] is not None and summary["time_to_acquire_s"] < 2.0
    assert summary["settling_time_s"] is not None and summary["settled_to_end"]
    assert summary["mode_switches"] == 1 and summary["lost_episodes"] == 0
    assert summary["steady_state_error_m"] < 0.05
    steady = after(trace, summary["settling_time_s"])
    assert all(abs(r["true_distance_m"] - 2.0) < 0.1 for r in steady)
    assert abs(trace[-1]["true_distance_m"] - 2.0) < 0.05
    assert abs(np.mean([r["true_distance_m"] for r in after(trace, 10.0)]) - 2.0) < 0.05
    assert all(abs(r["true_bearing_deg"]) < 1.0 for r in after(trace, 5.0))  # psi_r -> 0
    assert summary["bearing_abs_mean_deg"] < 0.5
    # the drone stopped on the line of sight it acquired the pedestrian on
    last = trace[-1]
    assert math.hypot(last["ped_x"] - last["x"], last["ped_y"] - last["y"]) == pytest.approx(2.1, abs=0.1)
    assert math.atan2(last["ped_y"] - last["y"], last["ped_x"] - last["x"]) == pytest.approx(
        math.pi / 4, abs=0.05
    )
    for name, paths in summary["figures"].items():
        assert [Path(p).suffix for p in paths] == [".png", ".pdf"], name
        assert all(Path(p).stat().st_size > 1000 for p in paths)
    assert set(summary["figures"]) == {"trajectory", "distance", "bearing", "modes"}


def test_walking_pedestrian_followed_with_bounded_error(tmp_path):
    # the supervisor's limits lifted to the drone's own (0.8 m/s): the lag of the drone only
    free = ("safety.max_speed=0.8", "safety.blind_speed=0.8")
    summary, trace = simulate(tmp_path, "sim=walking", "sim.duration_s=30", *free)
    assert summary["lost_episodes"] == 0 and summary["mode_switches"] == 1
    walked = sum(
        math.hypot(b["ped_x"] - a["ped_x"], b["ped_y"] - a["ped_y"]) for a, b in zip(trace, trace[1:])
    )
    assert walked > 8.0  # 24 s at 0.4 m/s
    walking = after(trace, 8.0)  # 2 s after it starts walking
    assert all(r["mode"] == "TRACK" and r["true_distance_m"] is not None for r in walking)
    errors = np.array([abs(r["true_distance_m"] - 2.0) for r in walking])
    # measured at 96x128: max 0.20 m (the lag of the drone: speed x tau_s = 0.2 m), mean 0.15 m
    assert errors.max() < 0.3
    assert errors.mean() < 0.2
    assert max(abs(r["true_bearing_deg"]) for r in walking) < 10.0
    # the default limits: backing off from the walker is motion the camera does not see, at most
    # blind_speed (0.25 m/s) against its 0.4 m/s; it comes closer (measured: max error 0.62 m,
    # mean 0.34 m), never nearer than min_distance, and the drone keeps facing it
    summary, trace = simulate(tmp_path / "default", "sim=walking", "sim.duration_s=30")
    assert summary["lost_episodes"] == 0 and summary["interventions"]["blind_speed"] > 0
    errors = np.array([abs(r["true_distance_m"] - 2.0) for r in after(trace, 8.0)])
    assert errors.max() < 0.7 and errors.mean() < 0.4
    assert summary["min_distance_m"] > 1.0 + 0.4
    assert max(abs(r["true_bearing_deg"]) for r in after(trace, 8.0)) < 10.0


def test_random_detection_drops_keep_track(tmp_path):
    summary, trace = simulate(tmp_path, "sim=drops")
    visible = [r for r in trace if r["truth_box"] is not None]
    assert 0.2 < summary["detections_dropped"] / len(visible) < 0.4
    assert summary["mode_switches"] == 1 and summary["lost_episodes"] == 0  # the counters hold TRACK
    assert all(r["mode"] == "TRACK" for r in after(trace, 1.0))
    assert summary["steady_state_error_m"] < 0.05
    # the same drops without the counters' patience do lose the target
    impatient, _ = simulate(tmp_path / "impatient", "sim=drops", "controller.lost_threshold=2")
    assert impatient["lost_episodes"] >= 1


def test_real_loss_searches_then_reacquires(tmp_path):
    summary, trace = simulate(tmp_path, "sim=lost")  # no box from 8 s to 12 s
    assert summary["lost_episodes"] == 1 and summary["mode_switches"] == 3
    lost_at = next(r["t"] for r in trace if r["switched"] and r["mode"] == "SEARCH")
    assert lost_at == pytest.approx(8.0 + 0.9, abs=0.01)  # the 10th miss in a row
    search = [r for r in trace if lost_at <= r["t"] and r["mode"] == "SEARCH"]
    assert max(r["psi_c_deg"] for r in search) - min(r["psi_c_deg"] for r in search) >= 44.0  # it turned
    back = next(r["t"] for r in trace if r["switched"] and r["mode"] == "TRACK" and r["t"] > lost_at)
    assert back > 12.0
    assert summary["final_mode"] == "TRACK"
    assert abs(trace[-1]["true_distance_m"] - 2.0) < 0.05


def test_disturbance_oscillates_around_the_equilibrium_without_drift(tmp_path):
    calm, calm_trace = simulate(tmp_path / "calm", "sim.duration_s=40")
    gusty, trace = simulate(tmp_path / "gusty", "sim=disturbance")
    assert gusty["lost_episodes"] == 0
    assert gusty["oscillation_m"] > 0.05 and gusty["oscillation_m"] > 5 * calm["oscillation_m"]
    d = np.array([r["true_distance_m"] for r in after(trace, 10.0)])
    ref = np.mean([r["true_distance_m"] for r in after(calm_trace, 10.0)])
    assert abs(d.mean() - ref) < 0.03  # around the undisturbed equilibrium ...
    thirds = np.array_split(d, 3)
    assert max(abs(p.mean() - ref) for p in thirds) < 0.04  # ... all along: no drift
    assert abs(gusty["drift_m_per_s"]) * 30.0 < 0.05
    winds = np.array([[r["wind_x"], r["wind_y"]] for r in after(trace, 6.0)])
    assert winds.std(axis=0).min() > 0.05  # the gusts blew


def test_constant_push_is_a_steady_offset(tmp_path):
    calm, _ = simulate(tmp_path / "calm", "sim.duration_s=30")
    pushed, trace = simulate(tmp_path / "push", "sim=push")
    # 0.2 m/s along +x with tau_pos 0.5 s: 0.1 m off the command, 0.1 cos(45 deg) closer
    assert pushed["mean_distance_m"] - calm["mean_distance_m"] == pytest.approx(-0.0707, abs=0.02)
    assert pushed["oscillation_m"] < 0.05
    late = after(trace, 20.0)
    assert np.ptp([r["x"] for r in late]) < 0.01


def test_same_seed_same_run_other_seed_other_drops(tmp_path):
    cfg = [
        "sim=disturbance",
        "sim.duration_s=8",
        "sim.detection.drop_prob=0.3",
        "sim.disturbance.start_s=0",
    ]
    clock = ("detect_ms", "depth_ms", "control_ms", "latency_ms")

    def strip(trace):
        return [{k: v for k, v in r.items() if k not in clock} for r in trace]

    _, a = simulate(tmp_path / "a", *cfg)
    _, b = simulate(tmp_path / "b", *cfg)
    _, c = simulate(tmp_path / "c", *cfg, "seed=1")
    assert strip(a) == strip(b)
    assert [r["dropped"] for r in a] != [r["dropped"] for r in c]
    assert [r["wind_x"] for r in a] != [r["wind_x"] for r in c]


def test_measured_timing_advances_by_the_latency(tmp_path):
    summary, trace = simulate(tmp_path, "timing=measured", "sim.duration_s=0.5")
    assert summary["timing"] == "measured"
    for r, nxt in zip(trace, trace[1:]):
        assert r["dt"] == pytest.approx(max(r["latency_ms"] / 1e3, 1e-3), abs=2e-5)
        assert nxt["t"] == pytest.approx(r["t"] + r["dt"], abs=2e-4)
    assert len(trace) > 10  # far more steps than 0.5 s / 0.1 s: the loop is faster than 10 Hz


@pytest.mark.parametrize("timing", ["fixed", "measured"])
def test_measured_timing_applies_each_command_one_computation_late(timing):
    cfg = SimConfig(image_size=(48, 64), timing=timing, controller={"search_wait_s": 0.0})
    sim = Simulation(cfg)  # a 45 deg search turn commanded at every step
    flown = []  # the supervised setpoint each velocity setpoint flies towards, per step
    velocity = sim.supervisor.velocity

    def record(t, pose=None):
        sp = sim.supervisor.setpoint  # measured timing: none yet while the first step computes
        if sp is not None:
            flown[-1].add((sp.p, round(math.degrees(sp.psi), 3)))
        return velocity(t, pose)

    sim.supervisor.velocity = record
    recs = []
    while sim.t < 0.4 and len(recs) < 400:  # measured steps are shorter than the 50 ms tick
        flown.append(set())
        recs.append(sim.step())
    commands = [((r["sp_x"], r["sp_y"]), r["sp_psi_deg"]) for r in recs]
    flown = [{((round(p[0], 4), round(p[1], 4)), a) for p, a in step} for step in flown]
    expected = commands if timing == "fixed" else commands[:1] + commands[:-1]
    # the setpoint ticks of a step (every 50 ms; a measured step may be shorter and have none)
    # fly one setpoint: this step's (fixed) or the previous one's (measured)
    ticked = [k for k in range(1, len(recs)) if flown[k]]
    assert len(ticked) >= 3 and all(flown[k] == {expected[k]} for k in ticked)
    assert commands[0] != commands[1] and (timing == "measured" or len(ticked) == len(recs) - 1)


def test_depth_model_path_runs_with_a_random_network(tmp_path):
    """depth=model with a random-init depthnet_b0 checkpoint: it runs and writes the summary
    (a random network says nothing about accuracy)."""
    torch = pytest.importorskip("torch")
    from depthnet.checkpoint import model_checkpoint, save_checkpoint
    from depthnet.models import build_model

    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "random_b0.pt", model_checkpoint(build_model("depthnet_b0")))
    threads = torch.get_num_threads()
    try:  # one thread: these 2-core machines are shared, and threads=1 is a setting to exercise
        summary, trace = simulate(
            tmp_path,
            "depth=model",
            f"model_path={ckpt}",
            "threads=1",
            "sim.duration_s=1",
            "sim.image_size=[64,96]",
        )
    finally:
        torch.set_num_threads(threads)
    assert "depthnet_b0" in summary["depth"] and set(SUMMARY_KEYS) <= set(summary)
    assert len(trace) == 10 and all(r["depth_ms"] > 0 for r in trace)
    assert any(r["mode"] == "TRACK" and r["estimate_m"] is not None for r in trace)


def test_depth_model_runs_the_network_at_the_cameras_frame_size(tmp_path):
    """An exported model in the simulator runs at the camera's frame size on every backend
    (not resized to OpenVINO's default static 480x640: a network's metric depth holds for the
    input scale it was trained at): the simulator's depth equals ONNX Runtime's on the frame
    as it is."""
    pytest.importorskip("torch")
    pytest.importorskip("openvino")
    import numpy as np
    import torch

    from depthnet.export.exporter import export_onnx
    from depthnet.models import build_model
    from depthnet.runtime.onnx_runtime import OnnxDepthModel
    from depthnet.sim.cli import depth_source

    torch.manual_seed(0)
    onnx = tmp_path / "b0.onnx"
    export_onnx(build_model("depthnet_b0", decoder_channels=16).eval(), onnx)
    frame = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    reference = OnnxDepthModel(onnx).predict(frame)
    for backend in ("openvino", "onnxruntime"):
        cfg = compose_cfg(["depth=model", f"model_path={onnx}", f"backend={backend}", "precision=fp32"])
        depth = depth_source(cfg)
        got = depth(frame, None)
        assert got.shape == (64, 96)
        assert np.abs(got - reference).max() <= 1e-3 * float(reference.max()), backend
        if backend == "openvino":
            assert depth.model.static_size == (64, 96)


def test_depth_model_without_a_path_is_refused(tmp_path):
    with pytest.raises(ValueError, match="model_path=PATH"):
        simulate(tmp_path, "depth=model")
    with pytest.raises(ValueError, match="depth must be one of"):
        simulate(tmp_path, "depth=lidar")


def test_boxes_come_from_the_detector_when_one_is_given():
    class Fixed:
        path = Path("fixed.onnx")

        def __init__(self):
            self.frames = []

        def detect(self, frame):
            self.frames.append(frame.shape)
            return [Detection((60.0, 20.0, 70.0, 90.0), "person", 0.7)]

    det = Fixed()
    sim = Simulation(SimConfig(image_size=(96, 128), duration_s=0.5), detector=det)
    trace = sim.run()
    assert det.frames == [(96, 128, 3)] * 5  # BGR frames of the render size
    assert trace[0]["truth_box"] is None and trace[0]["detections"] == 1  # out of view, yet detected
    assert trace[-1]["mode"] == "TRACK" and trace[-1]["box"] == [60.0, 20.0, 70.0, 90.0]


def test_hydra_main_writes_into_the_run_dir(tmp_path, monkeypatch):
    """A tiny ``hydra.main`` wrapper, as the ``depthnet`` command registers it."""
    from depthnet.sim.cli import main

    task = hydra.main(version_base="1.3", config_path=str(CONFIGS), config_name="simulate")(main)
    run_dir = tmp_path / "hydra_run"
    argv = ["depthnet-simulate", *SMALL, "sim.duration_s=1", "figures=false", f"hydra.run.dir={run_dir}"]
    monkeypatch.setattr(sys, "argv", argv)
    task()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["scenario"] == "paper" and summary["steps"] == 10
    assert (run_dir / "trace.jsonl").is_file() and (run_dir / ".hydra" / "config.yaml").is_file()


def test_every_scenario_composes():
    for name in (
        "paper",
        "walking",
        "disturbance",
        "push",
        "drops",
        "lost",
        "approach",
        "blackout",
        "stall",
        "obstacle",
    ):
        from depthnet.sim.cli import sim_config

        cfg = sim_config(compose_cfg([f"sim={name}"]))
        assert cfg.name == name and cfg.image_size == (240, 320)
    with pytest.raises(ValueError, match="unknown key"):
        SimConfig.from_dict({"room": {"sise": [1, 1, 1]}})


# ----------------------------------------------------------------------------- building blocks
def test_pedestrian_path_walks_at_its_speed_and_loops():
    cfg = PedestrianConfig(start=(1.0, 1.0), speed=0.5, waypoints=[(3.0, 1.0), (3.0, 2.0)], start_time_s=1.0)
    path = PedestrianPath(cfg, face=(0.0, 1.0))
    assert path.state(0.5) == (1.0, 1.0, 180.0, False)  # standing, facing the drone
    x, y, heading, walking = path.state(3.0)  # 1 m along +x
    assert (x, y, heading, walking) == (pytest.approx(2.0), pytest.approx(1.0), pytest.approx(0.0), True)
    x, y, heading, _ = path.state(6.0)  # 2 m along +x, then 0.5 m along +y
    assert (x, y, heading) == (pytest.approx(3.0), pytest.approx(1.5), pytest.approx(90.0))
    assert path.state(100.0) == (3.0, 2.0, pytest.approx(90.0), False)  # arrived
    looped = PedestrianPath(PedestrianConfig(start=(1.0, 1.0), speed=1.0, waypoints=[(2.0, 1.0)], loop=True))
    assert looped.state(2.5)[:2] == (pytest.approx(1.5), pytest.approx(1.0))  # 2 m round, 0.5 m on
    assert looped.state(1.5)[2] == pytest.approx(180.0)  # on the way back


def test_drone_lag_speed_limit_and_push_offset():
    room = (10.0, 10.0)
    still = Disturbance(DisturbanceConfig(), np.random.default_rng(0))
    drone = Drone(DroneConfig(start=(1.0, 1.0), yaw_deg=0.0, max_speed=0.5), room, still)
    drone.advance(0.0, 1.0, (6.0, 1.0), math.radians(90.0))
    assert drone.x == pytest.approx(1.5, abs=1e-6)  # 5 m away: the speed limit, 0.5 m in 1 s
    # yaw: 90 deg/s until 27 deg short (27 / 0.3 s = 90 deg/s), at 0.7 s; then the 0.3 s lag
    assert math.degrees(drone.yaw) == pytest.approx(90.0 - 27.0 * math.exp(-1.0), abs=0.5)
    drone = Drone(DroneConfig(start=(1.0, 1.0), max_speed=5.0, tau_pos_s=0.5), room, still, physics_dt_s=1e-3)
    drone.advance(0.0, 0.5, (2.0, 1.0), 0.0)
    assert drone.x == pytest.approx(2.0 - math.exp(-1.0), abs=2e-3)  # first-order lag: 1 - e^-1 of the way
    push = Disturbance(DisturbanceConfig(kind="push", push=(0.2, 0.0)), np.random.default_rng(0))
    drone = Drone(DroneConfig(start=(5.0, 5.0), tau_pos_s=0.5), room, push)
    drone.advance(0.0, 10.0, (5.0, 5.0), 0.0)
    assert drone.x == pytest.approx(5.0 + 0.5 * 0.2, abs=1e-6)  # tau_pos * push off the command
    drone.advance(10.0, 100.0, (20.0, 5.0), 0.0)
    assert drone.x == pytest.approx(10.0 - 0.3)  # the wall margin


def test_gusts_are_zero_mean_with_the_configured_spread():
    gust = Disturbance(
        DisturbanceConfig(kind="gusts", gust_sigma=0.2, gust_tau_s=0.5), np.random.default_rng(0)
    )
    w = np.array([gust.advance(0.01 * i, 0.01) for i in range(100_000)])
    assert np.abs(w.mean(axis=0)).max() < 0.03
    assert w.std(axis=0) == pytest.approx([0.2, 0.2], rel=0.1)


def test_floor_range_is_the_horizontal_distance():
    """A frontal wall 3 m away seen by a camera tilted 10 deg up: every pixel's floor range is
    its horizontal distance, not the z-depth."""
    from depthnet.sim.world import RoomConfig
    from depthnet.synthetic import CameraPose, render_view

    scene = RoomConfig(size=(6.0, 8.0, 2.8)).scene(0)
    rgb, depth, meta = render_view(scene, CameraPose(3.0, 4.0, 1.0, 0.0, -10.0), 48, 64)
    rng = floor_range(depth, meta)
    centre = rng[20:28, 28:36]  # the wall at x = 6: 3 m ahead
    assert np.allclose(centre, np.hypot(3.0, np.abs(np.arange(28, 36) - 31.5) / meta["fx"] * 3.0), atol=0.02)
    assert not np.allclose(depth[20:28, 28:36], centre, atol=0.02)
