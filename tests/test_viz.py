"""OpenCV visualisation: fixed-range colour maps, grids, error-vs-distance plots, overlays."""

import cv2
import numpy as np
import pytest
import torch

from depthnet.viz import colorize_depth, colorize_error, draw_boxes, error_vs_distance, qualitative_grid


def _depth(h=24, w=32, lo=0.5, hi=8.0):
    return np.tile(np.linspace(lo, hi, w), (h, 1))


@pytest.mark.parametrize("cmap", ["magma", "inferno", "turbo"])
def test_colorize_depth_shape_and_invalid(cmap):
    d = _depth()
    d[0, 0], d[0, 1], d[0, 2] = 0.0, np.nan, -3.0
    img = colorize_depth(d, 10.0, cmap=cmap, invalid_color=(1, 2, 3))
    assert img.shape == (24, 32, 3) and img.dtype == np.uint8
    assert (img[0, :3] == [1, 2, 3]).all()
    assert not (img[1:] == [1, 2, 3]).all(axis=-1).any()


def test_colorize_depth_fixed_range():
    a = np.full((4, 4), 3.0)
    b = _depth(4, 4, 0.5, 9.0)
    b[2, 2] = 3.0
    ca, cb = colorize_depth(a, 10.0), colorize_depth(b, 10.0)
    assert (ca[0, 0] == cb[2, 2]).all()  # same depth -> same colour in different frames
    expected = cv2.applyColorMap(np.array([[round(0.3 * 255)]], np.uint8), cv2.COLORMAP_MAGMA)[0, 0]
    assert (ca[0, 0] == expected).all()
    far = colorize_depth(np.full((2, 2), 25.0), 10.0)  # beyond max_depth: saturates
    top = cv2.applyColorMap(np.array([[255]], np.uint8), cv2.COLORMAP_MAGMA)[0, 0]
    assert (far == top).all()
    assert colorize_depth(torch.full((1, 4, 4), 3.0), 10.0).shape == (4, 4, 3)
    with pytest.raises(ValueError):
        colorize_depth(a, 10.0, cmap="jet")


def test_colorize_error():
    gt = np.full((4, 4), 2.0)
    gt[0, 0] = 0.0
    pred = gt + 0.5
    img = colorize_error(pred, gt, max_error=1.0, invalid_color=(0, 0, 255))
    assert img.shape == (4, 4, 3) and img.dtype == np.uint8
    assert (img[0, 0] == [0, 0, 255]).all()
    mid = cv2.applyColorMap(np.array([[128]], np.uint8), cv2.COLORMAP_INFERNO)[0, 0]
    assert (img[1, 1] == mid).all()


def test_qualitative_grid_png(tmp_path):
    rgb_u8 = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    rgb_f = torch.rand(3, 24, 32)  # float CHW in [0, 1]
    gt = _depth()
    gt[:5, :5] = 0.0  # hole
    pred = torch.from_numpy(_depth(12, 16)).float()  # half resolution: resized to the RGB size
    out = tmp_path / "grid.png"
    grid = qualitative_grid([(rgb_u8, gt, pred), (rgb_f, gt, gt)], max_depth=10.0, out_path=out)
    back = cv2.imread(str(out))
    assert back is not None and back.shape == grid.shape
    assert grid.shape[1] == 4 * 32 and grid.shape[0] == 28 + 2 * 24
    assert (grid[28, :32] == rgb_u8[0, :, ::-1]).all()  # RGB shown in BGR order
    assert (grid[28:33, 32:37] == 128).all() and (grid[28:33, 96:101] == 128).all()  # holes marked grey
    assert (grid[:28] < 128).any()  # titles drawn


def test_error_vs_distance(tmp_path):
    gt = _depth(8, 10, 1.0, 9.0)  # columns at 1, 1.89, ..., 9 m
    pred = gt * 1.1
    out = tmp_path / "err.png"
    res = error_vs_distance([pred, torch.from_numpy(pred)], [gt, gt], bins=[0.0, 5.0, 10.0], out_path=out)
    assert res["bin_edges"] == [0.0, 5.0, 10.0]
    assert res["count"] == [2 * 8 * 5, 2 * 8 * 5]
    assert res["abs_rel"] == pytest.approx([0.1, 0.1])
    near = gt[0, :5]
    assert res["rmse"][0] == pytest.approx(np.sqrt(np.mean((0.1 * near) ** 2)))
    img = cv2.imread(str(out))
    assert img is not None and img.ndim == 3
    empty = error_vs_distance([pred], [gt], bins=5, min_depth=0.0, max_depth=20.0)
    assert empty["abs_rel"][-1] is None and empty["rmse"][-1] is None and len(empty["count"]) == 5


def test_error_vs_distance_clips_prediction():
    gt = np.full((2, 2), 5.0)
    pred = np.full((2, 2), 50.0)  # clipped to max_depth = 10
    res = error_vs_distance([pred], [gt], bins=1)
    assert res["abs_rel"] == pytest.approx([1.0])


def test_draw_boxes():
    frame = np.zeros((120, 160, 3), np.uint8)
    out = draw_boxes(frame, [(10, 40, 60, 100), (100, 0, 140, 30)], [3.4231, None], color=(0, 255, 0))
    assert out.shape == frame.shape and out.dtype == np.uint8
    assert frame.max() == 0  # input untouched
    assert (out[70, 10] == [0, 255, 0]).all()  # left edge of the first box
    assert out[10:38, 10:80].any()  # label above the first box
    assert not out[32:38, 85:98].any()  # nothing beyond the label
    assert draw_boxes(frame, [(1, 1, 5, 5)]).any()
    with pytest.raises(ValueError):
        draw_boxes(frame, [(1, 1, 5, 5)], ["a", "b"])


def test_one_inf_pixel_does_not_blacken_a_unit_range_image():
    from depthnet.viz import _rgb_to_bgr

    img = np.full((4, 4, 3), 0.5)
    img[0, 0, 0] = np.inf
    out = _rgb_to_bgr(img)
    assert out[1:, 1:].mean() == 128
