"""The simulator flies controller -> safety supervisor -> simulated adapter: the safety scenarios
(configs/sim/{approach,blackout,stall,odometry,obstacle}.yaml) at 60x80 with fixed timing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from depthnet.drone import open_drone
from depthnet.follow.types import VelocityCommand
from depthnet.sim.adapter import SimDrone

pytest.importorskip("hydra")
from hydra import compose, initialize_config_dir  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SMALL = ["sim.image_size=[60,80]", "figures=false"]


def simulate(tmp_path: Path, *overrides: str):
    from depthnet.sim.cli import main

    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose("simulate", overrides=[*SMALL, f"out_dir={tmp_path}", *overrides])
    summary = main(cfg)
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    trace = [json.loads(line) for line in (tmp_path / "trace.jsonl").read_text().splitlines()]
    return summary, trace


def test_approach_keeps_min_distance_also_when_the_controller_asks_for_less(tmp_path):
    summary, trace = simulate(tmp_path / "default", "sim=approach")
    assert summary["min_distance_m"] >= 1.0 - 0.1  # measured 1.22
    assert summary["steady_state_error_m"] < 0.1 and not summary["landed"]
    walked = trace[-1]["ped_x"] - trace[0]["ped_x"]
    assert walked == pytest.approx(-2.8, abs=0.01)  # 4 m -> 1.2 m from the drone's start
    summary, trace = simulate(tmp_path / "close", "sim=approach", "controller.d_desired=0.5")
    assert summary["min_distance_m"] >= 1.0 - 0.1  # measured 1.04: the supervisor holds the line
    assert summary["interventions"]["min_distance"] > 0
    late = [r["axis_distance_m"] for r in trace if r["t"] >= 12.0]
    assert np.mean(late) == pytest.approx(1.1, abs=0.1)  # at min_distance from the estimate, not 0.5
    assert summary["max_speed_m_s"] <= 0.5 + 1e-6 and summary["setpoints_sent"] == 16 * 20


def test_blackout_searches_then_lands_lost_land_s_later(tmp_path):
    summary, trace = simulate(tmp_path, "sim=blackout")
    assert summary["landed"] is True and summary["interventions"]["target_lost_land"] == 1
    last_seen = max(r["t"] for r in trace if r["box"] is not None)
    assert last_seen < 10.0
    land = next(r["t"] for r in trace if r["action"] == "land")
    assert land == pytest.approx(last_seen + 30.0, abs=0.11)
    searching = [r for r in trace if 11.0 <= r["t"] < land]
    assert {r["mode"] for r in searching} == {"SEARCH"}
    assert np.ptp([r["yaw_deg"] for r in searching]) > 90.0  # it turned while searching
    z = [r["z"] for r in trace if r["t"] >= land]
    assert z[0] > 0.8 and z[-1] == 0.0 and all(a >= b for a, b in zip(z, z[1:]))  # a descent
    assert trace[-1]["landed"]


def test_a_lost_odometry_holds_flies_on_when_it_is_back_then_lands(tmp_path):
    summary, trace = simulate(tmp_path, "sim=odometry")
    assert summary["interventions"]["odometry_lost_hold"] == 2
    assert summary["interventions"]["odometry_lost_land"] == 1 and summary["landed"] is True
    lost = [r["t"] for r in trace if r["odometry_lost"]]
    assert lost[0] == pytest.approx(10.0) and len(lost) == 15 + 80
    assert max(r["speed_m_s"] for r in trace if 9.0 <= r["t"] < 10.0) > 0.1  # following the walker
    held = [r for r in trace if 10.0 <= r["t"] < 11.5]
    assert {r["action"] for r in held} == {"hold"} and held[0]["interventions"] == {"odometry_lost_hold": 1}
    assert all(r["speed_m_s"] < 0.02 for r in held if r["t"] >= 11.0)  # stopped within 1 s
    back = [r for r in trace if 11.5 <= r["t"] < 14.0]
    assert {r["action"] for r in back} == {"fly"} and max(r["speed_m_s"] for r in back) > 0.1
    land = next(r["t"] for r in trace if r["landing"])
    assert land == pytest.approx(19.0, abs=0.11)  # link_land_s into the second gap
    assert {r["action"] for r in trace if r["t"] >= 19.1} == {"land"}
    assert all(r["z"] == pytest.approx(1.0) for r in trace if r["t"] < 18.9)
    assert trace[-1]["z"] < 1.0


def test_no_pose_from_the_start_holds_until_it_comes(tmp_path):
    over = ["sim.drone.odometry_gaps=[[0.0,2.0]]", "sim.duration_s=4.0"]
    summary, trace = simulate(tmp_path, "sim=odometry", *over)
    assert "NaN" not in (tmp_path / "trace.jsonl").read_text()  # no setpoint yet: null, not NaN
    assert trace[0]["x_c"] is None and {r["action"] for r in trace if r["t"] < 2.0} == {"hold"}
    assert all(r["speed_m_s"] == 0.0 for r in trace if r["t"] < 2.0) and not summary["landed"]
    assert summary["interventions"]["odometry_lost_hold"] == 1 and trace[-1]["action"] == "fly"


def test_stall_holds_then_lands(tmp_path):
    summary, trace = simulate(tmp_path, "sim=stall")
    assert summary["interventions"]["frame_timeout_hold"] == 1
    assert summary["interventions"]["link_lost_land"] == 1
    assert summary["landed"] is True and summary["steps_stalled"] == 70
    stalled = [r for r in trace if r["stalled"]]
    assert stalled[0]["t"] == pytest.approx(10.0)
    held = [r for r in trace if 11.0 <= r["t"] < 14.85]  # the last frame at 9.9 s: hold at 10.9, land at 14.9
    assert all(r["speed_m_s"] < 1e-6 and r["z"] == pytest.approx(1.0) for r in held)
    assert next(r["t"] for r in trace if r["landing"]) == pytest.approx(15.0, abs=0.11)
    assert {r["action"] for r in trace if r["t"] >= 17.0} == {"land"}  # the frames back: they say land
    assert trace[-1]["z"] == 0.0


def test_obstacle_pillar_keeps_its_distance(tmp_path):
    summary, trace = simulate(tmp_path, "sim=obstacle")
    assert summary["min_obstacle_distance_m"] >= 0.5  # measured 0.79
    assert summary["interventions"]["obstacle"] > 0
    assert summary["settling_time_s"] is not None and summary["steady_state_error_m"] < 0.1
    # the same run with a 1 cm obstacle distance flies past the pillar closer
    tight, _ = simulate(tmp_path / "tight", "sim=obstacle", "safety.obstacle_distance=0.01")
    assert tight["min_obstacle_distance_m"] < 0.5


def test_sim_adapter_flies_velocities_and_lands_with_a_descent():
    drone = open_drone("sim", setpoint_hz=20.0)
    assert isinstance(drone, SimDrone) and drone.frame == "map"
    drone.connect()
    x0, y0, z0, _ = drone.telemetry().pose
    drone.send(VelocityCommand(vx=0.4, vy=0.0, yaw_rate=0.1, frame="body"))
    drone.advance(0.0, 1.0)
    x, y, z, yaw = drone.telemetry().pose
    # a body-frame velocity is turned into the map frame with the yaw at the start of the advance
    assert (x - x0, y - y0) == pytest.approx((0.4, 0.0)) and yaw == pytest.approx(0.1)
    drone.land()
    drone.advance(1.0, 1.0)
    assert drone.telemetry().pose[2] == pytest.approx(z0 - 0.5) and not drone.landed
    drone.advance(2.0, 1.5)
    assert drone.landed and drone.telemetry().in_air is False
    assert drone.stats()["setpoints_sent"] == 1 and drone.stats()["landed"] is True
