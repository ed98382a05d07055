"""The tracker with identities (depthnet.follow.tracker), the target policy (depthnet.follow.target)
and the controller following one track id (depthnet.follow.controller, follow_ids)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from depthnet.follow.controller import SEARCH, TRACK, ControllerConfig, TrackingController
from depthnet.follow.target import TargetPolicy, parse_target
from depthnet.follow.tracker import ByteTracker, TrackerConfig, assign, rotation_shift
from depthnet.follow.types import Detection, Measurement


def person(cx: float, cy: float = 120.0, w: float = 40.0, h: float = 110.0, score: float | None = 0.9):
    return Detection((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), "person", score)


def ids_of(out):
    return [d.track_id for d in out]


def test_assign_equals_scipy_optimum():
    rng = np.random.default_rng(0)
    for k in range(200):
        n, m = (int(v) for v in rng.integers(0, 7, 2))
        cost = rng.random((n, m))
        if k % 3 == 0:
            cost = np.round(cost * 3)  # ties
        r1, c1 = linear_sum_assignment(cost)
        r2, c2 = assign(cost)
        assert len(r2) == min(n, m) and len(set(c2)) == len(c2)
        assert cost[r2, c2].sum() == pytest.approx(cost[r1, c1].sum(), abs=1e-9)


def test_identities_survive_a_crossing_with_occlusion():
    """A walks right, B walks left and passes in front of A; A has no box while hidden."""
    tracker = ByteTracker()
    a_id = b_id = None
    for k in range(60):
        xa, xb = 60.0 + 3.0 * k, 250.0 - 3.0 * k
        dets = [person(xb, w=50, h=130, score=0.95)]  # B is nearer: bigger
        hidden = abs(xa - xb) < 30
        if not hidden:
            dets.append(person(xa))
        out = tracker.update(dets)
        if k >= 2:
            b = out[0].track_id
            assert b is not None
            b_id = b_id or b
            assert b == b_id, f"frame {k}: B changed id"
            if not hidden:
                a_id = a_id or out[1].track_id
                assert out[1].track_id == a_id, f"frame {k}: A changed id"
    assert a_id != b_id


def test_reacquires_within_track_buffer_and_not_after():
    cfg = TrackerConfig(track_buffer=15)
    tracker = ByteTracker(cfg)
    for _ in range(5):
        first = tracker.update([person(100.0)])[0].track_id
    for _ in range(15):  # hidden for the whole buffer
        tracker.update([])
    assert tracker.update([person(102.0)])[0].track_id == first
    for _ in range(16):  # one frame more than the buffer
        tracker.update([])
    out = [tracker.update([person(102.0)])[0].track_id for _ in range(3)]
    assert out[0] is None and out[1] not in (None, first)


def test_low_score_boxes_keep_a_track_but_start_none():
    tracker = ByteTracker()
    for k in range(5):
        tid = tracker.update([person(100.0 + k)])[0].track_id
    for k in range(5, 15):  # half hidden: the detector's score drops below high_score
        out = tracker.update([person(100.0 + k, score=0.3), person(260.0, score=0.3)])
        assert out[0].track_id == tid
        assert out[1].track_id is None  # a low-score box alone never becomes a track
    assert tracker.update([person(116.0)])[0].track_id == tid


def test_camera_rotation_compensation_keeps_the_id():
    """The drone turns 6 deg per frame: a standing person moves ~30 px per frame in the image."""
    focal, cx, step = 350.0, 160.0, math.radians(6.0)
    for compensate, same in ((True, True), (False, False)):
        tracker = ByteTracker(TrackerConfig(match_iou=0.3))
        ids = []
        for k in range(8):
            u = cx - focal * math.tan(math.radians(20.0) - k * step)  # bearing 20 deg left, turning left
            out = tracker.update(
                [person(u)], camera_yaw_change=step if compensate and k else None, focal=focal, cx=cx
            )
            ids.append(out[0].track_id)
        assert (len(set(ids[2:])) == 1 and ids[2] is not None) is same
    fn = rotation_shift(math.radians(10.0), focal, cx)
    assert fn(cx) == pytest.approx(cx + focal * math.tan(math.radians(10.0)))


def test_target_policies():
    ms = [
        Measurement(Detection((0, 0, 10, 30), "person", 0.9, 1), 4.0, 0.3),
        Measurement(Detection((100, 0, 140, 90), "person", 0.5, 2), 2.0, -0.05),
        Measurement(Detection((60, 0, 70, 20), "person", 0.7, 3), None, 0.01),
    ]
    assert parse_target("nearest").pick(ms) == 1
    assert parse_target("largest").pick(ms) == 1
    assert parse_target("center").pick(ms) == 2
    assert parse_target("score").pick(ms) == 0
    assert parse_target("id=3").pick(ms) == 2
    assert parse_target("ID=7").pick(ms) is None
    assert parse_target("id=3") == TargetPolicy("id", 3) and str(parse_target("id=3")) == "id=3"
    for bad in ("closest", "id=0", "id=x", ""):
        with pytest.raises(ValueError, match="--target"):
            parse_target(bad)
    with pytest.raises(ValueError, match="controller.target"):
        ControllerConfig(target="far")


def _meas(dets):
    return [Measurement(d, 2.5, math.atan2(160 - (d.box[0] + d.box[2]) / 2, 350)) for d in dets]


def test_controller_never_takes_over_another_id():
    cfg = ControllerConfig(follow_ids=True, id_memory=20)
    ctl = TrackingController(cfg)
    a = Detection((150, 60, 170, 180), "person", 0.9, 1)
    b = Detection((40, 40, 90, 200), "person", 0.9, 2)  # nearer by the box, farther by distance below
    t = 0.0
    for _ in range(5):
        cmd = ctl.step(t, (0, 0, 0), [Measurement(a, 2.0, 0.0), Measurement(b, 3.0, 0.3)])
        t += 0.1
    assert cmd.mode == TRACK and cmd.track_id == 1 and cmd.target == 0
    modes = []
    for _ in range(15):  # A gone; B in plain view
        cmd = ctl.step(t, (0, 0, 0), [Measurement(b, 3.0, 0.3)])
        t += 0.1
        modes.append(cmd.mode)
        assert cmd.target is None and cmd.track_id == 1
    assert modes[-1] == SEARCH  # lost -> the paper's search, B never followed
    for _ in range(3):  # A back within id_memory: re-acquired
        cmd = ctl.step(t, (0, 0, 0), [Measurement(b, 3.0, 0.3), Measurement(a, 2.0, 0.0)])
        t += 0.1
    assert cmd.mode == TRACK and cmd.track_id == 1 and cmd.target == 1
    # A gone for longer than id_memory: released, then the policy picks B anew (after SEARCH)
    for _ in range(25):
        cmd = ctl.step(t, (0, 0, 0), [])
        t += 0.1
    assert cmd.mode == SEARCH and cmd.track_id is None
    for _ in range(3):
        cmd = ctl.step(t, (0, 0, 0), [Measurement(b, 3.0, 0.3)])
        t += 0.1
    assert cmd.mode == TRACK and cmd.track_id == 2


def test_controller_without_ids_keeps_the_old_choice():
    ctl = TrackingController(ControllerConfig())
    dets = [Detection((0, 0, 10, 10), "person", 0.4), Detection((50, 0, 60, 10), "person", 0.8)]
    assert ctl.choose(_meas(dets)) == 1
    ctl.last_box = (0, 0, 10, 10)
    assert ctl.choose(_meas(dets)) == 0
    # with follow_ids, boxes without a track id are not followed
    assert TrackingController(ControllerConfig(follow_ids=True)).choose(_meas(dets)) is None


def test_tracker_cost_per_frame():
    """Not asserted: the cost of one update with 3 people and a false positive (printed)."""
    tracker = ByteTracker()
    rng = np.random.default_rng(0)
    n = 300
    t0 = time.perf_counter()
    for k in range(n):
        dets = [person(60 + 2 * k % 200 + rng.normal(0, 2)), person(150.0), person(250 - k % 100)]
        dets.append(person(rng.uniform(0, 320), score=0.65))
        tracker.update(dets)
    ms = 1e3 * (time.perf_counter() - t0) / n
    print(f"\ntracker: {ms:.3f} ms per frame (4 boxes, {len(tracker.tracks)} tracks kept)")
    assert ms > 0


def test_a_dark_box_has_no_colour_descriptor_and_does_not_break_its_track():
    """A black torso has no chromaticity: no descriptor (not a "black" one that no lit frame of
    the same person matches), so the track survives the light coming up."""
    from depthnet.follow.tracker import ByteTracker, TrackerConfig, appearance

    box = (30.0, 10.0, 60.0, 60.0)
    dark = np.zeros((64, 96, 3), np.uint8)
    assert appearance(dark, box) is None
    assert appearance(np.full((64, 96, 3), 90, np.uint8), box) is not None
    tracker = ByteTracker(TrackerConfig())
    ids = []
    for i in range(8):
        image = np.full((64, 96, 3), min(255, 40 * i), np.uint8)  # black, then brighter grey
        shifted = (box[0] + i, box[1], box[2] + i, box[3])
        (d,) = tracker.update([Detection(shifted, "person", 0.9)], image=image)
        ids.append(d.track_id)
    assert ids[1:] == [ids[1]] * 7 and ids[1] is not None
