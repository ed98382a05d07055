"""The safety supervisor (depthnet.follow.safety): each limit, each intervention reason, the
obstacle read-out of a depth map, and the one validation of the controller / safety settings,
also through the real command lines."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthnet.follow.config import ControlConfigError, control_configs
from depthnet.follow.controller import SEARCH, TRACK, Command, ControllerConfig
from depthnet.follow.obstacles import half_fov, obstacle_points, to_map
from depthnet.follow.safety import FLY, HOLD_ACTION, LAND, REASONS, SafetyConfig, Supervisor, closest_velocity

ROOT = Path(__file__).resolve().parents[1]
BOX = (10.0, 10.0, 20.0, 40.0)


def track(t, p_c, psi_c=0.0, *, d=2.0, p_t=None, box=BOX, switched=False, hold=False) -> Command:
    """A TRACK command with a target (a box, its distance ``d`` and position ``p_t``)."""
    return Command(
        t=t,
        mode=TRACK,
        psi_c=psi_c,
        p_c=p_c,
        switched=switched,
        hold=hold,
        target=0,
        box=box,
        d_xy=d,
        p_t=p_t,
    )


def search(t, p_c=(0.0, 0.0), psi_c=0.0) -> Command:
    return Command(t=t, mode=SEARCH, psi_c=psi_c, p_c=p_c)


def sup(**limits) -> Supervisor:
    return Supervisor(SafetyConfig(**limits), frame="map")


WIDE = math.radians(60.0)  # a wide camera: nothing below is blind unless a test says so


# ----------------------------------------------------------------------------- config
def test_defaults_are_the_issue_s():
    cfg = SafetyConfig()
    assert (cfg.max_speed, cfg.max_yaw_rate, cfg.min_distance, cfg.geofence) == (0.5, 45.0, 1.0, 5.0)
    assert (cfg.distance_jump, cfg.obstacle_distance, cfg.blind_speed) == (1.5, 0.8, 0.25)
    assert (cfg.lost_land_s, cfg.frame_timeout_s, cfg.link_land_s) == (30.0, 1.0, 5.0)


@pytest.mark.parametrize(
    "group, key, value, message",
    [
        ("controller", "k_p", "abc", "controller.k_p: expected a finite number, got 'abc'"),
        ("controller", "k_p", 0, "controller.k_p: must be > 0, got 0"),
        ("controller", "k_p", -1, "controller.k_p: must be > 0, got -1"),
        ("controller", "d_desired", 0, "controller.d_desired: must be > 0"),
        ("controller", "k_psi", float("nan"), "controller.k_psi: expected a finite number"),
        ("controller", "lost_threshold", 2.5, "controller.lost_threshold: expected an integer >= 1"),
        ("controller", "iou_keep", 1.5, "controller.iou_keep: must be <= 1"),
        ("controller", "offset", "sideways", "controller.offset: offset must be one of"),
        ("controller", "gain", 1, "controller.gain: unknown controller setting"),
        ("safety", "max_speed", -0.5, "safety.max_speed: must be > 0, got -0.5"),
        ("safety", "min_distance", 0, "safety.min_distance: must be > 0"),
        ("safety", "geofence", float("inf"), "safety.geofence: expected a finite number"),
        ("safety", "blind_speed", True, "safety.blind_speed: expected a finite number, got True"),
        ("safety", "link_land_s", 0.5, "safety.link_land_s: must be >= safety.frame_timeout_s"),
    ],
)
def test_one_validation_names_the_key(group, key, value, message):
    with pytest.raises(ControlConfigError) as e:
        control_configs(**{group: {key: value}})
    assert str(e.value).startswith(message)
    flags = {("controller", "k_p"): "--k-p", ("safety", "max_speed"): "--max-speed"}
    if (group, key) in flags:  # the ground station names its flag
        with pytest.raises(ControlConfigError, match=f"^{flags[group, key]}: "):
            control_configs(**{group: {key: value}}, key=lambda g, n: flags[g, n])


def test_validation_builds_both_configs_and_direct_construction_checks_too():
    c, s = control_configs({"k_p": 2, "preset": "paper"}, {"max_speed": 1})
    assert c.k_p == 2.0 and c.offset == "paper" and s.max_speed == 1.0 and s.min_distance == 1.0
    with pytest.raises(ValueError, match="safety.max_speed"):
        SafetyConfig(max_speed=0)
    with pytest.raises(ValueError, match="controller.d_desired"):
        ControllerConfig(d_desired=-2)


def test_follow_core_modules_import_no_framework():
    for name in ("safety", "obstacles", "config"):
        tree = ast.parse((ROOT / "depthnet" / "follow" / f"{name}.py").read_text())
        mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        mods += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert {m.split(".")[0] for m in mods} <= {
            "__future__",
            "math",
            "functools",
            "collections",
            "dataclasses",
            "typing",
            "numpy",
            "depthnet",
        }
        assert all(m.startswith("depthnet.follow") for m in mods if m.startswith("depthnet"))


# ----------------------------------------------------------------------------- position clamps
def test_speed_limit_on_the_setpoint_and_the_velocity():
    s = sup()
    sp = s.supervise(0.0, track(0.0, (3.0, 0.0), p_t=(5.0, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    assert sp.p == pytest.approx((0.5, 0.0)) and "speed_limit" in sp.reasons  # max_speed x 1 s
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert tick.action == FLY and tick.command.speed == pytest.approx(0.5) and "speed_limit" in tick.reasons
    assert tick.command.frame == "map" and tick.command.vx == pytest.approx(0.5)
    near = s.supervise(0.1, track(0.1, (0.1, 0.0), p_t=(2.1, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    assert near.reasons == () and s.velocity(0.1, (0.0, 0.0, 0.0)).command.vx == pytest.approx(0.1 / 0.5)


def test_yaw_rate_limit():
    s = sup()
    s.supervise(0.0, search(0.0, (0.0, 0.0), math.radians(45)), (0.0, 0.0, 0.0), half_fov=WIDE)
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert tick.command.yaw_rate == pytest.approx(math.radians(45.0)) and tick.reasons == ("yaw_rate_limit",)
    tick = s.velocity(0.1, (0.0, 0.0, math.radians(40)))
    assert tick.command.yaw_rate == pytest.approx(math.radians(5) / 0.3) and tick.reasons == ()


def test_min_distance_clamps_a_controller_set_for_less_and_backs_off():
    s = sup()
    # d_desired 0.5: the controller asks to stand 0.5 m from the person at (3, 0)
    sp = s.supervise(0.0, track(0.0, (1.9, 0.0), d=1.6, p_t=(3.0, 0.0)), (1.4, 0.0, 0.0), half_fov=WIDE)
    assert sp.reasons == () and sp.p == (1.9, 0.0)
    sp = s.supervise(0.1, track(0.1, (2.5, 0.0), d=0.9, p_t=(3.0, 0.0)), (2.1, 0.0, 0.0), half_fov=WIDE)
    assert sp.p == pytest.approx((2.0, 0.0)) and sp.reasons == ("min_distance",)
    # measured nearer than min_distance (0.8 m): the setpoint and the barrier back the drone off
    tick = s.velocity(0.1, (2.2, 0.0, 0.0))
    assert tick.command.vx < -0.3 and "min_distance" in tick.reasons
    assert s.counts()["min_distance"] >= 2


def test_geofence_around_the_start():
    s = sup(max_speed=10.0)
    s.supervise(0.0, search(0.0), (1.0, 1.0, 0.0), half_fov=WIDE)  # the start
    sp = s.supervise(0.1, track(0.1, (9.0, 1.0), d=9.0, p_t=(11.0, 1.0)), (4.0, 1.0, 0.0), half_fov=WIDE)
    assert sp.p == pytest.approx((6.0, 1.0)) and sp.reasons == ("geofence",)


def test_distance_jump_moves_the_yaw_only():
    s = sup()
    s.supervise(0.0, track(0.0, (0.3, 0.0), d=2.3, p_t=(2.3, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    jumped = track(0.1, (2.3, 0.0), 0.2, d=4.3, p_t=(4.3, 0.0), box=(11, 10, 21, 40))
    sp = s.supervise(0.1, jumped, (0.0, 0.0, 0.0), half_fov=WIDE)
    assert sp.reasons == ("distance_jump",) and sp.p == pytest.approx((0.3, 0.0)) and sp.psi == 0.2
    assert sp.target == (2.3, 0.0)  # the barrier keeps the last trusted estimate
    # another person (boxes apart) or a reacquisition (switched) is no jump
    s.supervise(0.2, track(0.2, (0.3, 0.0), d=2.3, p_t=(2.3, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    other = track(0.3, (0.4, 0.0), d=4.3, p_t=(4.3, 0.0), box=(50, 10, 60, 40))
    assert s.supervise(0.3, other, (0.0, 0.0, 0.0), half_fov=WIDE).reasons == ()


# ----------------------------------------------------------------------------- velocity caps
def test_blind_speed_outside_the_field_of_view():
    s = sup()
    # backwards: the setpoint behind the drone, the camera looking along +x
    s.supervise(0.0, search(0.0, (-0.5, 0.0)), (0.0, 0.0, 0.0), half_fov=math.radians(30))
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert tick.command.speed == pytest.approx(0.25) and tick.reasons == ("blind_speed",)
    # sideways beyond the field of view (60 deg left of a 30 deg half field)
    s.supervise(0.1, search(0.1, (0.25, 0.433)), (0.0, 0.0, 0.0), half_fov=math.radians(30))
    assert s.velocity(0.1, (0.0, 0.0, 0.0)).reasons == ("blind_speed",)
    # ... and the same motion once the drone faces it
    assert "blind_speed" not in s.velocity(0.2, (0.0, 0.0, math.radians(60))).reasons


def test_obstacle_stops_the_motion_towards_it():
    s = sup()
    wall = np.array([[0.7, y] for y in np.linspace(-0.5, 0.5, 11)])  # 0.7 m ahead: nearer than 0.8
    s.supervise(0.0, search(0.0, (0.5, 0.0)), (0.0, 0.0, 0.0), obstacles=wall, half_fov=WIDE)
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert tick.command.vx <= 1e-9 and "obstacle" in tick.reasons
    far = np.array([[1.2, 0.0]])  # 1.2 m: the approach slowed to (1.2 - 0.8) / 0.2 s
    s.supervise(0.1, search(0.1, (0.5, 0.0)), (0.0, 0.0, 0.0), obstacles=far, half_fov=WIDE)
    tick = s.velocity(0.1, (0.0, 0.0, 0.0))
    assert tick.command.vx == pytest.approx(0.5) and "obstacle" not in tick.reasons
    s.supervise(0.2, search(0.2, (0.5, 0.0)), (0.3, 0.0, 0.0), obstacles=far, half_fov=WIDE)
    tick = s.velocity(0.2, (0.3, 0.0, 0.0))
    assert tick.command.vx == pytest.approx(0.2 / 0.5) and tick.reasons == ()
    s.supervise(0.3, search(0.3, (0.9, 0.0)), (0.3, 0.0, 0.0), obstacles=far, half_fov=WIDE)
    s.config.tau_s = 0.1
    tick = s.velocity(0.3, (0.35, 0.0, 0.0))
    assert tick.command.vx == pytest.approx((0.85 - 0.8) / 0.2) and "obstacle" in tick.reasons


def test_obstacles_out_of_view_are_remembered_for_obstacle_memory_s():
    """Map frame: a wall seen ahead is remembered once the drone has turned its back on it, so
    backing into it is barred; a remembered point back in view that the camera no longer sees is
    forgotten, and so is one older than obstacle_memory_s or farther than 3 m."""
    s = sup(obstacle_memory_s=2.0)
    narrow = math.radians(30.0)
    none = np.zeros((0, 2))
    wall = np.array([[0.7, y] for y in np.linspace(-0.3, 0.3, 7)])  # 0.7 m East
    east, west = (0.0, 0.0, 0.0), (0.0, 0.0, math.pi)
    assert len(s.supervise(0.0, search(0.0), east, obstacles=wall, half_fov=narrow).obstacles) == 7
    # facing West, the wall behind: remembered; a setpoint East (backwards) is barred
    sp = s.supervise(0.1, search(0.1, (0.5, 0.0), math.pi), west, obstacles=none, half_fov=narrow)
    tick = s.velocity(0.1, west)
    assert len(sp.obstacles) == 7 and tick.command.vx <= 1e-9 and "obstacle" in tick.reasons
    # facing East again, the camera sees no wall: the points in view go
    sp = s.supervise(0.2, search(0.2, (0.5, 0.0)), east, obstacles=none, half_fov=narrow)
    tick = s.velocity(0.2, east)
    assert len(sp.obstacles) == 0 and tick.command.vx == pytest.approx(0.5) and "obstacle" not in tick.reasons
    # seen, turned away from, then older than obstacle_memory_s: forgotten
    s.supervise(0.3, search(0.3), east, obstacles=wall, half_fov=narrow)
    assert (
        len(
            s.supervise(
                2.2, search(2.2, (0.0, 0.0), math.pi), west, obstacles=none, half_fov=narrow
            ).obstacles
        )
        == 7
    )
    sp = s.supervise(2.4, search(2.4, (0.5, 0.0), math.pi), west, obstacles=none, half_fov=narrow)
    tick = s.velocity(2.4, west)
    assert (
        len(sp.obstacles) == 0 and tick.command.vx == pytest.approx(0.25) and "obstacle" not in tick.reasons
    )
    # seen, then 3.2 m away (out of view behind): forgotten
    s.supervise(2.5, search(2.5), east, obstacles=wall, half_fov=narrow)
    far_west = (-2.5, 0.0, math.pi)
    sp = s.supervise(2.6, search(2.6, (-2.5, 0.0), math.pi), far_west, obstacles=none, half_fov=narrow)
    assert len(sp.obstacles) == 0


def _barrier_excess(tick, p, obstacles, target=None, cfg=SafetyConfig()):
    """How far the tick's velocity exceeds the approach speed each obstacle (and the person)
    allows at position ``p`` (<= 0: every barrier holds)."""
    v = np.array([tick.command.vx, tick.command.vy])
    r = np.asarray(obstacles, dtype=float) - np.asarray(p)
    d = np.hypot(r[:, 0], r[:, 1])
    excess = list((r / d[:, None]) @ v - np.maximum(0.0, (d - cfg.obstacle_distance) / cfg.guard_tau_s))
    if target is not None:
        r = np.asarray(target, dtype=float) - np.asarray(p)
        d = float(np.hypot(*r))
        excess.append(float(r @ v / d) - (d - cfg.min_distance) / cfg.guard_tau_s)
    return max(excess)


def test_every_obstacle_barrier_holds_at_once_in_a_corner():
    """Five points of a corner within reach: the velocity keeps every barrier, not only the last
    one projected on (projecting one after another let this one through at 0.23 m/s too fast)."""
    corner = np.array([[0.396, -1.009], [0.63, 0.978], [0.721, -0.38], [0.861, 0.592], [0.031, 0.847]])
    s = sup()
    s.supervise(0.0, search(0.0, (0.373, 0.46)), (0.0, 0.0, 0.0), obstacles=corner, half_fov=WIDE)
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert _barrier_excess(tick, (0.0, 0.0), corner) <= 1e-9 and "obstacle" in tick.reasons
    assert tick.command.speed > 0.05  # it still slides along where the corner leaves room
    rng = np.random.default_rng(0)
    for k in range(300):  # random corners and goals, a person among them half the time
        n = int(rng.integers(2, 7))
        ang, dist = rng.uniform(-math.pi / 2, math.pi / 2, n), rng.uniform(0.81, 1.2, n)
        pts = np.stack([dist * np.cos(ang), dist * np.sin(ang)], axis=1)
        goal = tuple(rng.uniform(-0.5, 0.5, 2))
        person = (float(rng.uniform(1.0, 2.0)), float(rng.uniform(-0.3, 0.3))) if k % 2 else None
        cmd = track(0.0, goal, d=float(np.hypot(*person)), p_t=person) if person else search(0.0, goal)
        s = sup()
        s.supervise(0.0, cmd, (0.0, 0.0, 0.0), obstacles=pts, half_fov=WIDE)
        tick = s.velocity(0.0, (0.0, 0.0, 0.0))
        assert _barrier_excess(tick, (0.0, 0.0), pts, person) <= 1e-9, (k, pts, goal, person)
        assert tick.command.speed <= 0.5 + 1e-9


def test_closest_velocity_is_the_nearest_one_that_keeps_every_barrier():
    from scipy.optimize import minimize

    # two walls of a corner 0.85 m ahead and to the left: (1, 1) m/s is cut to (0.25, 0.25)
    n = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert closest_velocity(np.array([1.0, 1.0]), n, np.array([0.25, 0.25])) == pytest.approx([0.25, 0.25])
    assert closest_velocity(np.array([0.1, 0.2]), n, np.array([0.25, 0.25])) == pytest.approx([0.1, 0.2])
    # one line's projection: sliding along a single wall
    assert closest_velocity(np.array([1.0, 0.3]), n[:1], np.array([0.0])) == pytest.approx([0.0, 0.3])
    # nothing keeps both: move forward at least 0.1 m/s, and not forward at all
    assert (
        closest_velocity(np.array([0.0, 0.0]), np.array([[-1.0, 0.0], [1.0, 0.0]]), np.array([-0.1, 0.0]))
        is None
    )
    rng = np.random.default_rng(1)
    for _ in range(60):  # against a general solver
        k = int(rng.integers(1, 6))
        ang = rng.uniform(-math.pi, math.pi, k)
        normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        allowed = rng.uniform(0.0, 0.6, k)
        v = rng.uniform(-1.0, 1.0, 2)
        got = closest_velocity(v, normals, allowed)
        ref = minimize(
            lambda x, v=v: float(np.sum((x - v) ** 2)),
            np.zeros(2),
            constraints=[{"type": "ineq", "fun": lambda x, a=allowed, n=normals: a - n @ x}],
            method="SLSQP",
            options={"ftol": 1e-12},
        ).x
        assert np.all(normals @ got <= allowed + 1e-7)
        assert np.sum((got - v) ** 2) <= np.sum((ref - v) ** 2) + 1e-6


def test_closest_velocity_among_hundreds_of_barriers_is_the_exhaustive_search_s():
    """A corner's remembered points by the hundred (the active set's case): the same velocity as
    trying every candidate, and None exactly where that finds none."""
    from depthnet.follow.safety import _nearest_keeping

    rng = np.random.default_rng(7)
    infeasible = 0
    for _ in range(40):
        k = int(rng.integers(50, 300))
        ang = rng.uniform(-math.pi, math.pi, k)
        normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        allowed = rng.uniform(0.0, 0.5, k)
        if rng.random() < 0.3:  # a person too near: back off at least 0.1-0.3 m/s
            normals = np.vstack([normals, [[1.0, 0.0]]])
            allowed = np.append(allowed, -rng.uniform(0.1, 0.3))
        v = rng.uniform(-0.6, 0.6, 2)
        got, ref = closest_velocity(v, normals, allowed), _nearest_keeping(v, normals, allowed)
        assert (got is None) == (ref is None)
        if ref is None:
            infeasible += 1
        else:
            assert got == pytest.approx(ref, abs=1e-6) and np.all(normals @ got <= allowed + 1e-7)
    assert 0 < infeasible < 40  # both kinds of case were met


def test_a_person_pressing_the_drone_against_a_wall_backs_it_off_only_as_far_as_the_wall_allows():
    s = sup()
    wall_behind = np.array([[-0.85, y] for y in np.linspace(-0.4, 0.4, 9)])  # back-off room: 0.25 m/s
    # the person 0.9 m ahead: the person's barrier alone wants at least 0.5 m/s backwards
    s.supervise(
        0.0,
        track(0.0, (0.0, 0.0), d=0.9, p_t=(0.9, 0.0)),
        (0.0, 0.0, 0.0),
        obstacles=wall_behind,
        half_fov=WIDE,
    )
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert tick.command.vx == pytest.approx(-0.25) and abs(tick.command.vy) < 1e-9
    assert {"obstacle", "min_distance"} <= set(tick.reasons)
    # no wall: it backs off as fast as max_speed, beyond the blind-speed cap
    s = sup()
    s.supervise(0.0, track(0.0, (0.0, 0.0), d=0.9, p_t=(0.9, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    assert s.velocity(0.0, (0.0, 0.0, 0.0)).command.vx == pytest.approx(-0.5)


def test_a_barrier_that_turns_the_motion_out_of_view_is_held_to_the_blind_speed():
    narrow = math.radians(20.0)
    wall = np.array([[0.8, 0.0]])  # right ahead, at obstacle_distance: no motion forward
    s = sup(max_speed=1.0)
    # the goal is ahead and a little to the left, in view; the wall leaves only the left, out of view
    s.supervise(0.0, search(0.0, (0.5, 0.15)), (0.0, 0.0, 0.0), obstacles=wall, half_fov=narrow)
    tick = s.velocity(0.0, (0.0, 0.0, 0.0))
    assert abs(tick.command.vx) <= 1e-9 and tick.command.vy == pytest.approx(0.25)
    assert {"obstacle", "blind_speed"} <= set(tick.reasons)


def test_obstacle_points_from_a_depth_map_mask_the_target_and_the_floor():
    h, w, f = 60, 80, 80.0
    depth = np.full((h, w), 5.0)
    depth[:, 30:40] = 1.0  # a pillar 1 m ahead, a bit left of the centre... and the target's box
    depth[55:, :] = 1.2  # floor-like rows below the slab (pitch 0: 1.2 m x 25 / 80 = 0.375 m down)
    pts = obstacle_points(depth, f, pitch_down_deg=0.0, band=0.3, exclude=[(30, 0, 35, 60)])
    near = pts[np.hypot(pts[:, 0], pts[:, 1]) < 1.5]
    assert len(near) >= 1 and np.allclose(near[:, 0], 1.0, atol=0.01)
    # the visible pillar columns 35..39 lie left of nothing: right of the centre (x > w/2 is right)
    assert np.all(near[:, 1] > 0)  # columns 35-39 are left of the image centre 40: y > 0 (left)
    everything = obstacle_points(depth, f, band=0.3)
    assert len(everything[np.hypot(everything[:, 0], everything[:, 1]) < 1.5]) > len(near) - 1
    assert half_fov(w, f) == pytest.approx(math.atan(0.5))
    assert to_map(np.array([[1.0, 0.0]]), (1.0, 2.0, math.pi / 2)) == pytest.approx(np.array([[1.0, 3.0]]))


def test_obstacle_points_skip_invalid_depths_and_follow_the_geometry_of_each_call():
    """NaN, inf, zero and negative depths are never obstacles (and raise no warning); the
    per-geometry rays are kept per (size, focal, pitch): a second size or pitch gets its own."""
    import warnings

    h, w, f = 40, 64, 60.0
    depth = np.full((h, w), np.nan)
    depth[:, :8] = np.inf
    depth[:, 8:16] = 0.0
    depth[:, 16:24] = -2.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert obstacle_points(depth, f, band=0.5).shape == (0, 2)
        depth[20, 40] = 2.0  # one valid pixel on the centre row: 2 m ahead, (40 - 32) / 60 x 2 m right
        (x, y), *_ = obstacle_points(depth, f, band=0.5)
    assert x == pytest.approx(2.0) and y == pytest.approx(-2.0 * 8 / 60)
    # the same depth seen pitched 30 degrees down: the centre-row pixel is 1 m below the camera
    assert obstacle_points(depth, f, pitch_down_deg=30.0, band=0.5).shape == (0, 2)
    assert obstacle_points(depth, f, pitch_down_deg=30.0, band=1.1)[0, 0] == pytest.approx(
        2.0 * math.cos(math.pi / 6)
    )
    wide = np.full((h, 2 * w), 3.0)  # another size in the same process: its own rays
    assert obstacle_points(wide, f, band=0.5, sectors=4).shape == (4, 2)


# ----------------------------------------------------------------------------- actions
def test_target_lost_lands_after_lost_land_s():
    s = sup(lost_land_s=3.0)
    s.supervise(0.0, track(0.0, (0.0, 0.0), p_t=(2.0, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    for k in range(1, 30):
        sp = s.supervise(0.1 * k, search(0.1 * k), (0.0, 0.0, 0.0), half_fov=WIDE)
        assert sp.action == FLY
    sp = s.supervise(3.0, search(3.0), (0.0, 0.0, 0.0), half_fov=WIDE)
    assert sp.action == LAND and s.velocity(3.0, (0, 0, 0)).action == LAND
    assert s.supervise(3.1, track(3.1, (0.0, 0.0), p_t=(2.0, 0.0)), (0, 0, 0)).action == LAND  # final
    assert s.counts() == {"target_lost_land": 1}


def test_stalled_frames_hold_then_land():
    s = sup()
    s.supervise(0.0, search(0.0, (0.2, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    assert s.velocity(0.95, (0, 0, 0)).action == FLY
    ticks = [s.velocity(1.0 + 0.05 * k, (0, 0, 0)) for k in range(20)]
    assert {t.action for t in ticks} == {HOLD_ACTION} and all(t.command.hold for t in ticks)
    assert s.counts() == {"frame_timeout_hold": 1}  # once per episode
    s.supervise(2.0, search(2.0, (0.2, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)  # frames again
    assert s.velocity(2.0, (0, 0, 0)).action == FLY
    assert s.velocity(7.0, (0, 0, 0)).action == LAND
    assert s.counts() == {"frame_timeout_hold": 1, "link_lost_land": 1}
    assert [r for _, r, _ in s.events] == ["frame_timeout_hold", "link_lost_land"]


def test_a_lost_pose_in_the_map_frame_holds_then_lands():
    """Map frame, the pose gone (odometry lost): hold at once, counted once an episode; a frame
    meanwhile says hold and leaves the setpoint alone; the pose back, the drone flies to the last
    setpoint; lost for link_land_s: land, for good."""
    s = sup(link_land_s=2.0)
    s.supervise(0.0, search(0.0, (0.4, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    assert s.velocity(0.05, (0.0, 0.0, 0.0)).command.vx == pytest.approx(0.5)
    ticks = [s.velocity(0.1 + 0.05 * k, None) for k in range(10)]
    assert {t.action for t in ticks} == {HOLD_ACTION} and all(t.command.hold for t in ticks)
    assert ticks[0].reasons == ("odometry_lost_hold",) and s.counts()["odometry_lost_hold"] == 1
    sp = s.supervise(0.3, search(0.3, (-3.0, 0.0)), None, half_fov=WIDE)
    assert sp.action == HOLD_ACTION and sp.reasons == ("odometry_lost_hold",) and sp.p == (0.0, 0.0)
    assert s.setpoint.p == (0.4, 0.0)  # unplaced: the frame's command changed nothing
    back = s.velocity(0.7, (0.2, 0.0, 0.0))
    assert back.action == FLY and back.command.vx == pytest.approx(0.2 / 0.5)
    assert s.velocity(0.75, None).action == HOLD_ACTION and s.counts()["odometry_lost_hold"] == 2
    assert s.velocity(2.7, None).action == HOLD_ACTION  # 1.95 s
    assert s.velocity(2.76, None).reasons == ("odometry_lost_land",)
    assert s.velocity(2.8, (0.1, 0.0, 0.0)).action == LAND  # final
    assert s.counts() == {"speed_limit": 1, "odometry_lost_hold": 2, "odometry_lost_land": 1}


def test_every_reason_is_named_and_logged_once_per_onset():
    assert len(REASONS) == 12 and len(set(REASONS)) == 12
    seen = []
    s = Supervisor(SafetyConfig(), on_event=lambda t, r, text: seen.append(r))
    s.supervise(0.0, search(0.0, (3.0, 0.0)), (0.0, 0.0, 0.0), half_fov=WIDE)
    for k in range(5):
        s.velocity(0.05 * k, (0.0, 0.0, 0.0))
    assert s.counts()["speed_limit"] == 6 and seen == ["speed_limit", "speed_limit"]  # frame + tick onsets


def test_body_frame_dead_reckons_the_remaining_displacement():
    s = Supervisor(SafetyConfig(), frame="body")
    s.supervise(0.0, search(0.0, (0.25, 0.0)), None, half_fov=WIDE)
    first = s.velocity(0.0)
    assert first.command.frame == "body" and first.command.vx == pytest.approx(0.5)
    s.velocity(0.2)  # flown 0.1 m at 0.5 m/s: 0.15 m left
    assert s.body_pose[0] == pytest.approx(0.1)
    assert s.velocity(0.3).command.vx == pytest.approx(0.15 / 0.5 * 0.0 + (0.25 - 0.1 - 0.03) / 0.5, abs=1e-6)
    # a held command keeps flying the last setpoint; a fresh one restarts from p = 0
    s.supervise(0.4, Command(t=0.4, mode=TRACK, psi_c=0.0, p_c=(0.0, 0.0), hold=True), None)
    assert s.setpoint.p == (0.25, 0.0)
    s.supervise(0.5, search(0.5, (0.1, 0.0)), None)
    assert s.body_pose == [0.0, 0.0, 0.0] and s.velocity(0.5).command.vx == pytest.approx(0.2)


# ----------------------------------------------------------------------------- command lines
def _cli(*args: str) -> subprocess.CompletedProcess:
    import os

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "depthnet", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=120,
    )


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "controller.k_p=abc",
            "depthnet simulate: error: controller.k_p: expected a finite number, got 'abc'",
        ),
        ("controller.k_p=0", "depthnet simulate: error: controller.k_p: must be > 0"),
        ("controller.k_p=-1", "depthnet simulate: error: controller.k_p: must be > 0"),
        ("controller.d_desired=0", "depthnet simulate: error: controller.d_desired: must be > 0"),
        ("safety.max_speed=-1", "depthnet simulate: error: safety.max_speed: must be > 0"),
    ],
)
def test_simulate_refuses_bad_control_keys(tmp_path, override, message):
    r = _cli("simulate", override, "figures=false", f"hydra.run.dir={tmp_path}")
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--k-p", "abc", "--k-p: expected a finite number"),
        ("--k-p", "0", "--k-p: must be > 0"),
        ("--k-p", "-1", "--k-p: must be > 0"),
        ("--d-desired", "0", "--d-desired: must be > 0"),
        ("--max-speed", "-1", "--max-speed: must be > 0"),
        ("--min-distance", "nan", "--min-distance: expected a finite number"),
    ],
)
def test_ground_station_refuses_bad_control_flags(tmp_path, flag, value, message):
    r = _cli("ground-station", "--model", str(tmp_path / "none.onnx"), "--source", "synthetic", flag, value)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr


def test_one_home_of_the_defaults():
    """configs/control/default.yaml names every controller / safety field with a null value (the
    dataclass's default), and the ground station's flags default to the same fields."""
    from dataclasses import fields

    import yaml

    from depthnet.station.cli import build_parser

    doc = yaml.safe_load((ROOT / "configs" / "control" / "default.yaml").read_text())
    # the target policy is simulate's top-level `target` key (the ground station's --target)
    assert set(doc["controller"]) == {f.name for f in fields(ControllerConfig)} - {"target"} | {"preset"}
    assert set(doc["safety"]) == {f.name for f in fields(SafetyConfig)}
    assert all(v is None for k, v in doc["controller"].items() if k != "preset")
    assert all(v is None for v in doc["safety"].values())
    args = build_parser().parse_args(["--model", "m.onnx", "--source", "synthetic"])
    assert (
        (args.d_desired, args.k_psi, args.k_p)
        == (2.0, 1.0, 1.0)
        == tuple(getattr(ControllerConfig(), n) for n in ("d_desired", "k_psi", "k_p"))
    )
    assert all(getattr(args, f.name) == getattr(SafetyConfig(), f.name) for f in fields(SafetyConfig))
