"""Several people in the simulator (depthnet.sim.people): occlusion boxes, the crossing and crowd
scenarios with the true and the perturbed boxes (goal: no identity switch, no time following
somebody else), and the same crossing without the tracker (which does switch)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from depthnet.sim.cli import sim_config
from depthnet.sim.loop import SimConfig, Simulation
from depthnet.sim.metrics import settle_distance, summarize
from depthnet.sim.people import BoxNoiseConfig, identity_summary, visible_boxes, with_boxes

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHORT = {"crossing": 14.0, "crowd": 17.0}  # both crossings / the hiding and the re-acquisition


def scenario(name: str, boxes: str = "true", **top) -> SimConfig:
    overrides = [f"sim={name}", f"boxes={boxes}"] + [f"{k}={v}" for k, v in top.items()]
    with initialize_config_dir(str(CONFIGS), version_base=None):
        cfg = compose("simulate", overrides=overrides)
    sim = sim_config(cfg)
    sim.image_size, sim.duration_s = (60, 80), SHORT[name]
    return sim


def run(sim: SimConfig):
    trace = Simulation(sim).run()
    return trace, summarize(trace, settle_distance(sim.controller))


@pytest.mark.parametrize("boxes", ["true", "perturbed"])
def test_crossing_keeps_the_target(boxes):
    trace, s = run(scenario("crossing", boxes))
    assert s["time_to_acquire_s"] is not None and s["time_to_acquire_s"] < 1.0
    # the second person did hide the target: TRACK steps without it while both are in front
    assert any(r["mode"] == "TRACK" and r["target_person"] is None for r in trace)
    assert any(r["detections"] >= 2 for r in trace)
    assert s["identity_switches"] == 0 and s["wrong_target_s"] == 0.0
    if boxes == "perturbed":
        assert s["detections_dropped"] > 0
        assert any(r["detections"] > 2 for r in trace)  # false boxes came


@pytest.mark.parametrize("boxes", ["true", "perturbed"])
def test_crowd_reacquires_the_same_person(boxes):
    trace, s = run(scenario("crowd", boxes))
    assert s["lost_episodes"] >= 1  # hidden behind the screen: SEARCH
    assert s["target_reacquired"] is True
    assert s["identity_switches"] == 0 and s["wrong_target_s"] == 0.0
    assert trace[-1]["target_person"] == 0 or trace[-2]["target_person"] == 0


def test_crossing_without_tracker_follows_the_wrong_person():
    sim = scenario("crossing")
    sim = SimConfig.from_dict(
        {
            "name": "crossing",
            "duration_s": SHORT["crossing"],
            "image_size": [60, 80],
            "pedestrian": {"start": sim.pedestrian.start},
            "people": sim.people,
            "boxes": {"min_visible": 0.35},
            "tracker": None,
        }
    )
    _, s = run(sim)
    assert s["identity_switches"] + s["wrong_target_s"] > 0


def test_occluded_person_has_a_partial_box_or_none():
    # person 0 behind person 1's pixels in the middle columns: the widest visible run is kept
    inst = np.full((70, 30), -1, dtype=np.int16)
    inst[2:62, 5:25] = -2  # person 0, 20 px wide
    inst[0:70, 10:22] = -3  # person 1 in front
    meta = {"instance": inst, "people": [{"bbox": [5, 2, 25, 62]}, {"bbox": [10, 0, 22, 70]}]}
    boxes = visible_boxes(meta, 2, 2, 0.0)
    assert boxes[0][0] == [5.0, 2.0, 10.0, 62.0] and boxes[1][0] == [10.0, 0.0, 22.0, 70.0]
    assert boxes[0][1] == pytest.approx(5 / (0.29 * 60))
    assert visible_boxes(meta, 2, 2, 0.35)[0] is None  # 5 px of a 60 px tall person: a sliver


def test_identity_summary_and_bad_keys():
    def rec(mode, tid, who):
        return {"mode": mode, "track_id": tid, "target_person": who, "dt": 0.1}

    trace = [rec("TRACK", 1, 0)] * 3 + [rec("TRACK", 1, None)] * 3 + [rec("TRACK", 1, 1), rec("TRACK", 2, 1)]
    out = identity_summary(trace)
    assert out["identity_switches"] == 2 and out["wrong_target_s"] == pytest.approx(0.2)
    assert out["target_reacquired"] is False
    assert identity_summary(trace[:6] + [rec("TRACK", 1, 0)])["target_reacquired"] is True
    assert identity_summary(trace[:3])["target_reacquired"] is None
    with pytest.raises(ValueError, match="boxes"):
        with_boxes(SimConfig(), "noisy")
    with pytest.raises(ValueError, match="sim.boxes.jitter"):
        BoxNoiseConfig(jitter=-1)
    with pytest.raises(ValueError, match="controller.target"):
        scenario("crossing", target="closest")
