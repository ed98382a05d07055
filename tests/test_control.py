"""The P-type tracking controller closed around a tiny kinematic drone (first-order lag)."""

from __future__ import annotations

import ast
import json
import math
import random
from pathlib import Path

import pytest

from depthnet.camera import PAPER_FOCAL, PAPER_WIDTH
from depthnet.follow.controller import (
    SEARCH,
    TRACK,
    Command,
    ControllerConfig,
    TrackingController,
)
from depthnet.follow.measure import bearing_rad
from depthnet.follow.types import Detection, iou, wrap_angle

DT = 1.0 / 30.0
HALF_FOV = math.atan2(PAPER_WIDTH / 2.0, PAPER_FOCAL)  # 24.5 deg


class Drone:
    """First-order lag towards the position and yaw commands."""

    def __init__(self, x=0.0, y=0.0, yaw=0.0, alpha=0.15):
        self.x, self.y, self.yaw, self.alpha = x, y, yaw, alpha

    @property
    def pose(self):
        return (self.x, self.y, self.yaw)

    def follow(self, cmd: Command):
        self.x += self.alpha * (cmd.p_c[0] - self.x)
        self.y += self.alpha * (cmd.p_c[1] - self.y)
        self.yaw = wrap_angle(self.yaw + self.alpha * wrap_angle(cmd.psi_c - self.yaw))

    def distance(self, target):
        return math.hypot(target[0] - self.x, target[1] - self.y)


def observe(drone: Drone, target, score=0.9):
    """The camera's view of a person at ``target``: [] when outside the field of view, else one
    measurement (Detection, D_XY, psi_r) with a box centred on the true bearing."""
    dx, dy = target[0] - drone.x, target[1] - drone.y
    d = math.hypot(dx, dy)
    psi_r = wrap_angle(math.atan2(dy, dx) - drone.yaw)
    if abs(psi_r) >= HALF_FOV or d < 0.3:
        return []
    x_obj = PAPER_WIDTH / 2.0 - PAPER_FOCAL * math.tan(psi_r)
    half_w = 0.25 * PAPER_FOCAL / d
    box = (x_obj - half_w, 100.0, x_obj + half_w, 400.0)
    assert bearing_rad(box) == pytest.approx(psi_r, abs=1e-9)
    return [(Detection(box, "person", score), d, bearing_rad(box))]


def fly(ctrl, drone, target, steps, t0=0.0, drop=None, flip_sign=False):
    """Closed loop for ``steps`` frames; ``drop(i)`` True blanks the detections of step i.
    ``flip_sign`` replaces p_c by the paper's printed p_e = p_d - p_t (computed by hand)."""
    cmds = []
    for i in range(steps):
        meas = observe(drone, target)
        if drop is not None and drop(i):
            meas = []
        cmd = ctrl.step(t0 + i * DT, drone.pose, meas)
        if flip_sign and cmd.mode == TRACK and cmd.p_t is not None:
            k = ctrl.config.k_p
            p_e = (drone.x - cmd.p_t[0], drone.y - cmd.p_t[1])
            cmd.p_c = (drone.x + k * p_e[0] - cmd.offset[0], drone.y + k * p_e[1] - cmd.offset[1])
        drone.follow(cmd)
        cmds.append(cmd)
    return cmds


TARGET = (2.5, 2.5)  # the paper's experiment: diagonally across the room, initially out of view


def test_static_target_converges_to_d_desired():
    ctrl, drone = TrackingController(), Drone()
    assert observe(drone, TARGET) == []  # 45 deg off the axis: the drone must search first
    cmds = fly(ctrl, drone, TARGET, 600)
    assert cmds[0].mode == SEARCH and cmds[0].psi_c == pytest.approx(math.pi / 4)
    assert cmds[0].p_c == (0.0, 0.0)
    switches = [c for c in cmds if c.switched]
    assert [c.mode for c in switches] == [TRACK]
    assert cmds[-1].mode == TRACK
    assert drone.distance(TARGET) == pytest.approx(2.0, abs=0.01)
    assert cmds[-1].psi_r == pytest.approx(0.0, abs=1e-3)
    assert cmds[-1].d_xy == pytest.approx(2.0, abs=0.01)
    assert cmds[-1].p_t == pytest.approx(TARGET, abs=1e-6)


def test_bearing_offset_mode_converges_to_d_desired():
    ctrl, drone = TrackingController(ControllerConfig(offset="bearing")), Drone()
    cmds = fly(ctrl, drone, TARGET, 600)
    assert cmds[-1].mode == TRACK
    assert drone.distance(TARGET) == pytest.approx(2.0, abs=0.01)
    assert cmds[-1].psi_r == pytest.approx(0.0, abs=1e-3)


def test_paper_preset_settles_at_2_83_m():
    cfg = ControllerConfig.preset("paper")
    assert cfg.offset == "paper" and cfg.d_desired == 2.0
    ctrl, drone = TrackingController(cfg), Drone()
    cmds = fly(ctrl, drone, TARGET, 600)
    assert cmds[-1].offset == (2.0, 2.0)
    assert drone.distance(TARGET) == pytest.approx(2.0 * math.sqrt(2.0), abs=0.01)
    assert (drone.x, drone.y) == pytest.approx((0.5, 0.5), abs=0.01)
    with pytest.raises(ValueError, match="unknown controller preset"):
        ControllerConfig.preset("nope")


def test_printed_error_sign_diverges():
    """p_e = p_d - p_t (the paper's definition) drives the drone away from the target."""
    drone = Drone()
    cmds = fly(TrackingController(), drone, TARGET, 60, flip_sign=True)
    first = next(i for i, c in enumerate(cmds) if c.mode == TRACK)
    d0 = math.dist((0.0, 0.0), TARGET)
    track = [c.d_xy for c in cmds[first:] if c.d_xy is not None]
    assert track and all(b >= a - 1e-9 for a, b in zip(track, track[1:]))  # grows monotonically
    assert drone.distance(TARGET) > d0 + 1.0
    # the same start with the sign used here closes in
    drone = Drone()
    fly(TrackingController(), drone, TARGET, 60)
    assert drone.distance(TARGET) < d0 - 0.5


def test_random_drops_keep_track_real_loss_searches_and_reacquires():
    rng = random.Random(1234)
    drops = [rng.random() < 0.3 for _ in range(900)]
    ctrl, drone = TrackingController(), Drone()
    cmds = fly(ctrl, drone, TARGET, 900, drop=lambda i: drops[i])
    first = next(i for i, c in enumerate(cmds) if c.mode == TRACK)
    assert all(c.mode == TRACK for c in cmds[first:])
    assert sum(drops[first:]) > 200  # the drops did happen
    assert drone.distance(TARGET) == pytest.approx(2.0, abs=0.01)

    # a real loss: nothing for 15 steps -> SEARCH at the 10th miss, with a 45 deg rotation
    yaw_before = drone.yaw
    t0 = 900 * DT
    loss = fly(ctrl, drone, TARGET, 15, t0=t0, drop=lambda i: True)
    assert [c.mode for c in loss[:9]] == [TRACK] * 9
    assert loss[8].not_detect_count == 9
    assert loss[9].mode == SEARCH and loss[9].switched
    assert loss[9].psi_c == pytest.approx(wrap_angle(yaw_before + math.pi / 4), abs=1e-3)
    assert all(c.mode == SEARCH for c in loss[9:])
    # the search turns the drone through 360 deg and it finds the pedestrian again
    after = fly(ctrl, drone, TARGET, 1500, t0=t0 + 15 * DT)
    back = [i for i, c in enumerate(after) if c.switched]
    assert back and after[back[0]].mode == TRACK
    assert after[-1].mode == TRACK
    assert drone.distance(TARGET) == pytest.approx(2.0, abs=0.01)


def test_counter_rules():
    ctrl = TrackingController()
    det = (Detection((300.0, 100.0, 340.0, 400.0), "person", 0.9), 3.0, 0.0)
    pose = (0.0, 0.0, 0.0)
    c = ctrl.step(0.0, pose, [det])
    assert (c.mode, c.detect_count, c.not_detect_count) == (SEARCH, 1, 0)
    c = ctrl.step(0.1, pose, [])
    assert (c.detect_count, c.not_detect_count) == (1, 1)
    c = ctrl.step(0.2, pose, [det])  # a detection resets the not-detect count
    assert (c.detect_count, c.not_detect_count) == (2, 0)
    c = ctrl.step(0.3, pose, [det])
    assert c.mode == TRACK and c.switched and (c.detect_count, c.not_detect_count) == (0, 0)
    # in SEARCH, lost_threshold misses in a row make earlier detections expire
    ctrl = TrackingController()
    ctrl.step(0.0, pose, [det])
    ctrl.step(0.1, pose, [det])
    for i in range(10):
        c = ctrl.step(0.2 + 0.1 * i, pose, [])
    assert (c.detect_count, c.not_detect_count) == (0, 0)
    assert ctrl.step(1.5, pose, [det]).mode == SEARCH


def test_search_rotations_wait_between_steps():
    ctrl = TrackingController(ControllerConfig(search_wait_s=1.0))
    yaws = [ctrl.step(0.1 * i, (1.0, 2.0, 0.0), []).psi_c for i in range(25)]
    steps = [round(math.degrees(b - a)) for a, b in zip(yaws, yaws[1:]) if abs(b - a) > 1e-9]
    assert math.degrees(yaws[0]) == pytest.approx(45.0)
    assert steps == [45, 45]  # at t = 1.0 and t = 2.0
    assert ctrl.step(2.5, (9.0, 9.0, 0.0), []).p_c == (1.0, 2.0)  # holds where the search began


def test_iou_keeps_the_tracked_person():
    ctrl = TrackingController(ControllerConfig(detect_threshold=1))
    a = Detection((100.0, 100.0, 160.0, 400.0), "person", 0.6)
    b = Detection((400.0, 100.0, 460.0, 400.0), "person", 0.9)
    pose = (0.0, 0.0, 0.0)

    def meas(*dets):
        return [(d, 3.0, bearing_rad(d.box)) for d in dets]

    assert ctrl.step(0.0, pose, meas(a)).target == 0
    moved_a = Detection((106.0, 102.0, 166.0, 402.0), "person", 0.5)
    c = ctrl.step(0.1, pose, meas(b, moved_a))  # b scores higher, a is the one tracked
    assert c.target == 1 and c.box == moved_a.box
    assert c.psi_r == pytest.approx(bearing_rad(moved_a.box))
    assert ctrl.step(0.2, pose, []).mode == TRACK  # a short miss keeps the last box
    assert ctrl.step(0.3, pose, meas(b, moved_a)).target == 1
    c = ctrl.step(0.4, pose, meas(b))  # a gone: the highest score
    assert c.target == 0 and c.box == b.box
    # without a tracked box the highest score wins; None scores rank lowest
    fresh = TrackingController(ControllerConfig(detect_threshold=1))
    assert fresh.step(0.0, pose, meas(Detection(a.box, "person", None), b)).target == 1
    assert iou(a.box, a.box) == 1.0 and iou(a.box, b.box) == 0.0


def test_missing_depth_aligns_yaw_and_holds_position():
    ctrl = TrackingController(ControllerConfig(detect_threshold=1))
    det = Detection((300.0, 100.0, 340.0, 400.0), "person", 0.9)
    psi = bearing_rad((200.0, 0.0, 240.0, 10.0))
    c = ctrl.step(0.0, (0.0, 0.0, 0.1), [(det, 4.0, 0.0)])
    assert c.mode == TRACK and c.p_c == pytest.approx((2.0 * math.cos(0.1), 2.0 * math.sin(0.1)))
    held = c.p_c
    c = ctrl.step(0.1, (0.5, 0.0, 0.1), [(det, None, psi)])
    assert c.mode == TRACK and c.p_c == held and c.d_xy is None and c.p_t is None
    assert c.psi_c == pytest.approx(0.1 + psi)
    assert c.not_detect_count == 0  # it is a detection for the counters
    c = ctrl.step(0.2, (0.6, 0.0, 0.2), [(det, float("nan"), psi)])
    assert c.p_c == held
    # with no position command yet, a depthless acquisition holds the drone's position
    ctrl = TrackingController(ControllerConfig(detect_threshold=1))
    assert ctrl.step(0.0, (1.0, -1.0, 0.0), [(det, None, 0.0)]).p_c == (1.0, -1.0)


def test_missed_step_in_track_holds_last_commands():
    ctrl = TrackingController(ControllerConfig(detect_threshold=1))
    det = Detection((200.0, 100.0, 240.0, 400.0), "person", 0.9)
    c = ctrl.step(0.0, (0.0, 0.0, 0.0), [(det, 3.0, bearing_rad(det.box))])
    held = (c.p_c, c.psi_c)
    c = ctrl.step(0.1, (0.3, 0.1, 0.05), [])
    assert c.mode == TRACK and (c.p_c, c.psi_c) == held and c.target is None


def test_command_json_schema():
    ctrl = TrackingController(ControllerConfig(detect_threshold=1, offset=(0.0, 2.0)))
    det = Detection((300.0, 100.0, 340.0, 400.0), "person", 0.9)
    doc = ctrl.step(1.5, (0.0, 0.0, 0.0), [(det, 3.0, bearing_rad(det.box))]).to_json()
    text = json.dumps(doc, allow_nan=False)
    assert json.loads(text) == doc
    assert not any(isinstance(v, dict) for v in doc.values())
    assert doc["schema"] == "depthnet.command/1" and doc["mode"] == "TRACK" and doc["switched"]
    assert doc["target"] == 0 and doc["box"] == [300.0, 100.0, 340.0, 400.0] and doc["label"] == "person"
    assert (doc["ox"], doc["oy"]) == (0.0, 2.0)
    assert doc["x_c"] == pytest.approx(3.0 * math.cos(doc["psi_r"]))
    search = TrackingController().step(0.0, (0.0, 0.0, 0.0), []).to_json()
    assert search["mode"] == "SEARCH" and search["target"] is None and search["d_xy"] is None
    assert set(search) == set(doc)


def test_config_validation():
    with pytest.raises(ValueError, match="offset"):
        ControllerConfig(offset="sideways")
    with pytest.raises(ValueError, match="two finite numbers"):
        ControllerConfig(offset=(1.0, math.inf))
    with pytest.raises(ValueError, match=r"controller.lost_threshold: expected an integer >= 1"):
        ControllerConfig(lost_threshold=0)


def test_module_is_torch_free():
    import depthnet.follow.controller as mod

    tree = ast.parse(Path(mod.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if n.split(".")[0] == "torch"]


class BodyFrameDrone(Drone):
    """A drone that turns each new body-frame setpoint into a map-frame goal at the pose of the
    step that produced it, keeps its goal on held commands, and lags towards it."""

    goal = None

    def follow(self, cmd: Command):
        assert cmd.reference == "body"
        if not cmd.hold:
            dx, dy = cmd.p_c
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            self.goal = (self.x + c * dx - s * dy, self.y + s * dx + c * dy, self.yaw + cmd.psi_c)
        gx, gy, gyaw = self.goal
        self.x += self.alpha * (gx - self.x)
        self.y += self.alpha * (gy - self.y)
        self.yaw = wrap_angle(self.yaw + self.alpha * wrap_angle(gyaw - self.yaw))


def test_body_frame_without_odometry_converges_to_d_desired():
    """No pose input: p_d = 0, psi_d = 0 each step; a drone that executes the new setpoints
    relative to its pose at capture still searches, acquires and settles at D_desired."""
    ctrl, drone = TrackingController(ControllerConfig(frame="body", offset="bearing")), BodyFrameDrone()
    cmds = []
    for i in range(900):
        cmd = ctrl.step(i * DT, None, observe(drone, TARGET))
        drone.follow(cmd)
        cmds.append(cmd)
    rotations = [c for c in cmds if c.mode == SEARCH and not c.hold]
    assert rotations and all(c.psi_c == pytest.approx(math.pi / 4) for c in rotations)  # never 90, 135 ...
    assert all(c.p_c == (0.0, 0.0) for c in cmds if c.mode == SEARCH)
    assert [c.mode for c in cmds if c.switched] == [TRACK] and cmds[-1].mode == TRACK
    assert drone.distance(TARGET) == pytest.approx(2.0, abs=0.01)
    assert cmds[-1].psi_r == pytest.approx(0.0, abs=1e-3) and cmds[-1].p_c == pytest.approx((0, 0), abs=0.01)
    assert cmds[-1].to_json()["reference"] == "body"


def test_hold_flag_and_body_frame_rules():
    det = (Detection((300.0, 100.0, 340.0, 400.0), "person", 0.9), 3.0, 0.0)
    ctrl = TrackingController(ControllerConfig(detect_threshold=1, search_wait_s=1.0))
    first = ctrl.step(0.0, (0.0, 0.0, 0.0), [])
    assert first.mode == SEARCH and not first.hold  # a rotation: a new setpoint
    assert ctrl.step(0.1, (0.0, 0.0, 0.0), []).hold  # waiting: the same setpoint again
    c = ctrl.step(0.2, (0.0, 0.0, 0.0), [det])
    assert c.mode == TRACK and c.switched and not c.hold
    missed = ctrl.step(0.3, (0.0, 0.0, 0.0), [])
    assert missed.hold and missed.to_json()["hold"] is True
    # body frame: a depthless detection aligns the yaw and stays where the drone is
    body = TrackingController(ControllerConfig(detect_threshold=1, frame="body", offset="bearing"))
    c = body.step(0.0, (5.0, 5.0, 1.0), [det])  # the pose is ignored
    assert c.p_c == pytest.approx((1.0, 0.0)) and c.psi_c == 0.0
    c = body.step(0.1, None, [(det[0], None, 0.2)])
    assert c.p_c == (0.0, 0.0) and c.psi_c == pytest.approx(0.2) and not c.hold
    for offset in ("standoff", "paper", (0.0, 2.0)):
        with pytest.raises(ValueError, match="body frame needs offset='bearing'"):
            ControllerConfig(frame="body", offset=offset)
    with pytest.raises(ValueError, match="frame must be one of"):
        ControllerConfig(frame="world")


def test_a_map_frame_step_without_a_pose_holds_and_changes_nothing():
    """The odometry lost (pose None in the map frame): a held command, the mode and counters as
    they were; before any setpoint its position is null in the JSON."""
    ctrl = TrackingController(ControllerConfig())
    first = ctrl.step(0.0, None, [])
    assert first.hold and first.mode == SEARCH and first.to_json()["x_c"] is None
    assert (ctrl.detect_count, ctrl.not_detect_count) == (0, 0)
    drone = Drone(0.0, 0.0, math.radians(45.0))
    cmds = fly(ctrl, drone, TARGET, 40)
    assert cmds[-1].mode == TRACK
    counts, last = (ctrl.detect_count, ctrl.not_detect_count), cmds[-1]
    lost = ctrl.step(40 * DT, None, observe(drone, TARGET))
    assert lost.hold and lost.mode == TRACK and (ctrl.detect_count, ctrl.not_detect_count) == counts
    assert (lost.p_c, lost.psi_c) == (ctrl.hold_p, ctrl.hold_psi) and lost.t == pytest.approx(40 * DT)
    assert last.p_c == ctrl.hold_p
