"""Distance read-outs (the network's paper §2.4, Machkour et al. 2023 §3.1, MoNA Bench eqs. 8-9)."""

import math

import numpy as np
import pytest
import torch

from depthnet.distance import (
    BOX_METHODS,
    READOUTS,
    Readout,
    box_distance,
    horizontal_distance,
    mask_distance,
    seventeen_point_pattern,
    static_target_table,
)
from depthnet.follow.measure import bearing_rad

H, W = 48, 64


def test_pattern_has_17_distinct_points_inside_the_box():
    box = (10, 5, 50, 45)
    pts = seventeen_point_pattern(box)
    assert pts.shape == (17, 2) and pts.dtype.kind == "i"
    assert len({tuple(p) for p in pts}) == 17
    assert np.all((pts[:, 0] >= 10) & (pts[:, 0] < 50) & (pts[:, 1] >= 5) & (pts[:, 1] < 45))
    assert tuple(pts[0]) == (30, 25)  # the centre first
    # all samples in the central half of the box: off the silhouette edges
    assert np.all(np.abs(pts[:, 0] - 30) <= 10) and np.all(np.abs(pts[:, 1] - 25) <= 10)


def test_pattern_rejects_empty_box():
    with pytest.raises(ValueError):
        seventeen_point_pattern((5, 5, 5, 10))


@pytest.mark.parametrize("method", ["17pt", "d_min", "d_avg", "d_median"])
def test_constant_plane_gives_exact_value(method):
    depth = np.full((H, W), 2.5)
    assert box_distance(depth, (10, 10, 40, 40), method) == pytest.approx(2.5)
    assert box_distance(torch.full((1, H, W), 2.5), (10, 10, 40, 40), method) == pytest.approx(2.5)


def test_box_over_a_step_edge():
    depth = np.full((H, W), 4.0)
    depth[:, 32:] = 2.0  # columns 32.. are closer
    box = (24, 8, 40, 40)  # 8 columns each side of the edge
    assert box_distance(depth, box, "d_min") == 2.0
    assert box_distance(depth, box, "d_avg") == pytest.approx(3.0)
    assert box_distance(depth, box, "d_median") == pytest.approx(3.0)
    # 17pt by hand: centre x = 32 (2 m); per ring 3 points at +x (2 m), 2 at x = 32 (2 m),
    # 3 at -x (4 m): 11 samples at 2 m and 6 at 4 m
    assert box_distance(depth, box, "17pt") == pytest.approx((11 * 2.0 + 6 * 4.0) / 17)


def test_partly_outside_box_is_clipped():
    depth = np.full((H, W), 3.0)
    depth[:, :10] = 1.0
    box = (-30, -10, 10, 20)  # visible part: columns 0..9, rows 0..19
    assert box_distance(depth, box, "d_avg") == pytest.approx(1.0)
    assert box_distance(depth, box, "17pt") == pytest.approx(1.0)


@pytest.mark.parametrize("box", [(10, 10, 10, 20), (70, 0, 90, 10), (-20, -20, -1, -1), (20, 10, 5, 30)])
def test_empty_or_outside_box_gives_none(box):
    depth = np.full((H, W), 3.0)
    for method in ("17pt", "d_min", "d_avg", "d_median"):
        assert box_distance(depth, box, method) is None


def test_all_invalid_gives_none_never_nan():
    depth = np.zeros((H, W))
    depth[:, :5] = np.nan
    depth[:, 5:10] = -1.0
    depth[:, 10:15] = np.inf
    for method in ("17pt", "d_min", "d_avg", "d_median"):
        assert box_distance(depth, (0, 0, W, H), method) is None
    assert mask_distance(depth, np.ones((H, W), bool)) is None


def test_invalid_pixels_are_skipped():
    depth = np.full((H, W), 2.0)
    depth[20:30, 20:30] = 0.0  # hole in the middle of the box, where the centre sample is
    assert box_distance(depth, (10, 10, 40, 40), "17pt") == pytest.approx(2.0)


def test_mask_distance():
    depth = np.arange(H * W, dtype=np.float64).reshape(H, W) / 100.0 + 1.0
    mask = np.zeros((H, W), bool)
    mask[0, :5] = True  # values 1.00 .. 1.04
    out = mask_distance(depth, mask)
    assert out == pytest.approx({"d_min": 1.0, "d_avg": 1.02, "d_median": 1.02})
    assert mask_distance(depth, np.zeros((H, W), bool)) is None
    with pytest.raises(ValueError):
        mask_distance(depth, np.ones((2, 2), bool))


def test_unknown_method():
    with pytest.raises(ValueError):
        box_distance(np.ones((H, W)), (0, 0, 5, 5), "mean")


def test_bearing_paper_camera():
    def bearing_deg(x, *camera):
        return math.degrees(bearing_rad((x, 0.0, x, 1.0), *camera))

    assert bearing_deg(320, 640, 700.819) == pytest.approx(0.0)
    assert bearing_deg(320) == pytest.approx(0.0)  # paper camera by default
    assert bearing_deg(320 - 700.819, 640, 700.819) == pytest.approx(45.0)  # left of centre: +
    assert bearing_deg(0, 640, 700.819) == pytest.approx(math.degrees(math.atan(320 / 700.819)))
    assert bearing_deg(640) == pytest.approx(-24.54, abs=0.01)


def test_horizontal_distance():
    assert horizontal_distance(2.0, pitch_down_deg=60.0) == pytest.approx(1.0)
    assert horizontal_distance(2.0, 0.0) == pytest.approx(2.0)
    assert horizontal_distance(2.0, 60.0) == pytest.approx(1.0)
    assert horizontal_distance(2.0, 45.0, 15.0) == pytest.approx(1.0)
    assert horizontal_distance(2.0, -30.0, -30.0) == pytest.approx(1.0)
    assert horizontal_distance(None, 10.0) is None


def test_static_target_table():
    records = [
        {"true_distance": 2.0, "estimate": 1.9, "scale": 1.0},
        {"true_distance": 2.0, "estimate": 2.1, "scale": 1.2},
        {"true_distance": 2.0, "estimate": None},
        {"true_distance": 4.5, "estimate": 5.4},
    ]
    rows, md = static_target_table(records)
    assert [r["target"] for r in rows] == ["2 m", "4.5 m", "all"]
    r2, r45, pooled = rows
    assert r2["true_distance"] == 2.0 and r2["n"] == 2 and r2["n_missing"] == 1
    assert r2["mean_estimate"] == pytest.approx(2.0)
    assert r2["are"] == pytest.approx(0.05)
    assert r2["cv_estimate"] == pytest.approx(0.1 / 2.0 * 100)
    assert r2["cv_scale"] == pytest.approx(0.1 / 1.1 * 100)
    assert (
        r45["are"] == pytest.approx(0.2) and r45["cv_estimate"] is None and r45["cv_scale"] is None
    )  # one frame: no CV
    assert (
        pooled["n"] == 3
        and pooled["n_missing"] == 1
        and pooled["are"] == pytest.approx((0.05 + 0.05 + 0.2) / 3)
    )
    assert pooled["cv_estimate"] is None
    assert "| 2 m | 2.000 | 2 | 1 | 2.000 | 5.0 | 5.0 | 9.1 |" in md
    assert "| 4.5 m | 4.500 | 1 | 0 | 5.400 | 20.0 | - | - |" in md


def test_static_target_table_groups_per_frame_truths_into_bins_or_by_label():
    """Truths read from ground truth differ in every frame: they are binned (0.25 m), or grouped
    by a target label, so the ARE and CV are over the frames of one target, not one frame."""
    records = [{"true_distance": t, "estimate": 1.1 * t} for t in (1.98, 2.03, 2.07)]
    records += [{"true_distance": 3.01, "estimate": 2.7}]
    rows, _ = static_target_table(records)
    assert [(r["target"], r["n"]) for r in rows] == [("2 m", 3), ("3 m", 1), ("all", 4)]
    assert rows[0]["are"] == pytest.approx(0.1) and rows[0]["cv_estimate"] == pytest.approx(0.0, abs=1e-9)
    assert len(static_target_table(records, bin_width=None)[0]) == 5  # exact values: 4 rows + all
    labelled = [dict(r, target="chair") for r in records[:3]] + [dict(records[3], target="door")]
    assert [r["target"] for r in static_target_table(labelled)[0]] == ["chair", "door", "all"]


def test_paired_read_out_samples_the_prediction_where_the_truth_is_valid():
    from depthnet.distance import paired_box_distances

    gt = np.full((40, 40), 2.0)
    gt[:, :20] = 0.0  # left half of the box: holes in the raw depth
    pred = np.full((40, 40), 2.2)
    pred[:, :20] = 9.0  # what the network says where the truth has nothing
    pairs = paired_box_distances(pred, gt, (0, 0, 40, 40))
    assert pairs["17pt"] == pytest.approx((2.0, 2.2)) and pairs["d_avg"] == pytest.approx((2.0, 2.2))
    assert box_distance(pred, (0, 0, 40, 40)) > 2.2 + 1.0  # the unpaired read-out would mix in the 9 m half
    measured = paired_box_distances(pred, gt, (0, 0, 40, 40), true_distance=2.5)
    assert measured["17pt"] == (2.5, box_distance(pred, (0, 0, 40, 40)))
    assert paired_box_distances(pred, gt, (50, 50, 60, 60))["17pt"] is None


def test_readout_registry_is_the_public_method_list_and_takes_a_new_read_out(monkeypatch):
    """`BOX_METHODS` lists `READOUTS`; one reducer + one registry line gives a read-out that
    box_distance, mask_distance and the paired read-out all use."""
    assert BOX_METHODS == tuple(READOUTS) == ("17pt", "d_min", "d_avg", "d_median")
    depth = np.arange(H * W, dtype=np.float64).reshape(H, W) / 100.0 + 1.0
    box = (8, 4, 40, 30)
    for name in BOX_METHODS:
        assert box_distance(depth, box, name) == pytest.approx(READOUTS[name](depth, box))
    monkeypatch.setitem(READOUTS, "d_max", Readout("pixels", lambda v: float(v.max())))
    assert box_distance(depth, box, "d_max") == pytest.approx(depth[4:30, 8:40].max())
    assert mask_distance(depth, np.ones((H, W), bool))["d_max"] == pytest.approx(depth.max())
    from depthnet.distance import paired_box_distances

    true, est = paired_box_distances(depth, depth, box)["d_max"]
    assert true == est == pytest.approx(depth[4:30, 8:40].max())


def test_read_outs_import_without_torch():
    """The ground station's read-outs run on ONNX Runtime hosts without PyTorch."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([repo, os.environ.get("PYTHONPATH", "")])}
    code = (
        "import sys, depthnet.distance, depthnet.arrays; assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
