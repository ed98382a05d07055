"""``depthnet predict`` (`depthnet.predict.images.main`) on an exported B0: a folder with a
corrupt image, the 16-bit PNG / .npy against `predict`, the .ply header, point count and
coordinates against the intrinsics, the colour bar, videos, globs, exit statuses."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from depthnet.api import load
from depthnet.camera import depth_to_mm_uint16, intrinsics
from depthnet.export.exporter import export_onnx
from depthnet.models import build_model
from depthnet.predict.images import colorbar_image, expand_inputs, main, nice_step
from depthnet.predict.pointcloud import backproject, camera_matrix, read_ply, write_ply
from depthnet.viz import colorize_depth


def smooth_frame(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (0, 0), 2)


@pytest.fixture(scope="module")
def onnx_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("predict") / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


@pytest.fixture
def folder(tmp_path):
    """photos/a.jpg (64x96), photos/sub/b.png (70x100), photos/sub/broken.png, photos/notes.txt."""
    root = tmp_path / "photos"
    (root / "sub").mkdir(parents=True)
    cv2.imwrite(str(root / "a.jpg"), smooth_frame(64, 96, 1))
    cv2.imwrite(str(root / "sub" / "b.png"), smooth_frame(70, 100, 2))
    (root / "sub" / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    (root / "notes.txt").write_text("not an image")
    return root


def test_folder_with_a_corrupt_image(onnx_model, folder, tmp_path, capsys):
    out = tmp_path / "out"
    fx, fy, cx, cy = 80.0, 75.0, 47.0, 33.5
    rc = main(
        ["--model", str(onnx_model), "--input", str(folder), "--out", str(out), "--quiet"]
        + ["--format", "png16,npy,color,ply", "--intrinsics", f"{fx},{fy},{cx},{cy}"]
    )
    err = capsys.readouterr().err
    assert rc == 0
    assert "broken.png" in err and "skipped (1)" in err and "2 input(s)" in err
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert written == sorted(
        [f"{s}{x}" for s in ("a", "sub/b") for x in (".depth.png", ".depth.npy", ".color.png", ".ply")]
    )
    est = load(onnx_model)
    for stem, src in (("a", folder / "a.jpg"), ("sub/b", folder / "sub" / "b.png")):
        image = cv2.imread(str(src))
        depth = est.predict(image)
        png = cv2.imread(str(out / f"{stem}.depth.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == depth.shape
        np.testing.assert_array_equal(png, depth_to_mm_uint16(depth))
        np.testing.assert_allclose(png / 1000.0, depth, atol=5e-4 + 1e-6)
        np.testing.assert_array_equal(np.load(out / f"{stem}.depth.npy"), depth)

        header, vertices = read_ply(out / f"{stem}.ply")
        assert header[:2] == ["ply", "format binary_little_endian 1.0"]
        assert f"element vertex {depth.size}" in header  # every pixel of a B0 sigmoid map is valid
        for prop in ("float x", "float y", "float z", "uchar red", "uchar green", "uchar blue"):
            assert f"property {prop}" in header
        assert len(vertices) == depth.size
        v, u = np.divmod(np.arange(depth.size), depth.shape[1])  # row-major pixel order
        z = depth.reshape(-1)
        np.testing.assert_allclose(vertices["z"], z, rtol=1e-6)
        np.testing.assert_allclose(vertices["x"], (u - cx) * z / fx, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(vertices["y"], (v - cy) * z / fy, rtol=1e-5, atol=1e-6)
        rgb = image.reshape(-1, 3)[:, ::-1]
        np.testing.assert_array_equal(
            np.stack([vertices["red"], vertices["green"], vertices["blue"]], 1), rgb
        )

        color = cv2.imread(str(out / f"{stem}.color.png"))
        assert color.shape[0] == depth.shape[0] and color.shape[1] > depth.shape[1]
        np.testing.assert_array_equal(color[:, : depth.shape[1]], colorize_depth(depth, est.max_depth))


def test_nothing_readable_exits_non_zero(onnx_model, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.jpg").write_bytes(b"nope")
    assert (
        main(["--model", str(onnx_model), "--input", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    )
    assert "x.jpg" in capsys.readouterr().err
    rc = main(
        ["--model", str(onnx_model), "--input", str(tmp_path / "none*.png"), "--out", str(tmp_path / "o")]
    )
    assert rc == 2 and "no file matches" in capsys.readouterr().err


def test_unwritable_output_is_refused_before_the_model_is_loaded(folder, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    rc = main(
        ["--model", str(tmp_path / "missing.onnx"), "--input", str(folder), "--out", str(blocker / "o")]
    )
    assert rc == 2 and "not writable" in capsys.readouterr().err
    rc = main(
        ["--model", str(tmp_path / "missing.onnx"), "--input", str(folder), "--out", str(tmp_path / "o")]
    )
    assert rc == 2 and "cannot load --model" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--model", "m.onnx", "--input", str(folder), "--out", "o", "--format", "png16,jpeg"])
    assert e.value.code == 2


def test_hfov_and_max_depth(onnx_model, tmp_path):
    image = tmp_path / "room.png"
    cv2.imwrite(str(image), smooth_frame(64, 96, 4))
    depth = load(onnx_model).predict(image)
    limit = float(np.median(depth))
    out = tmp_path / "out"
    rc = main(
        ["--model", str(onnx_model), "--input", str(image), "--out", str(out), "--quiet"]
        + ["--format", "png16,npy,ply", "--hfov", "90", "--max-depth", str(limit)]
    )
    assert rc == 0
    png = cv2.imread(str(out / "room.depth.png"), cv2.IMREAD_UNCHANGED)
    deep = depth > limit
    assert 0 < deep.sum() < depth.size
    assert (png[deep] == 0).all() and (png[~deep] == depth_to_mm_uint16(depth)[~deep]).all()
    np.testing.assert_array_equal(np.load(out / "room.depth.npy"), depth)  # the .npy keeps every depth
    _, vertices = read_ply(out / "room.ply")
    assert len(vertices) == int((~deep).sum())
    f = 96 / (2 * math.tan(math.radians(45)))
    v, u = np.nonzero(~deep)
    z = depth[~deep]
    np.testing.assert_allclose(vertices["x"], (u - 47.5) * z / f, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(vertices["y"], (v - 31.5) * z / f, rtol=1e-5, atol=1e-6)


def test_glob_mirrors_structure_and_keeps_colliding_names_apart(tmp_path):
    root = tmp_path / "data"
    (root / "x" / "y").mkdir(parents=True)
    for name in ("x/a.jpg", "x/a.png", "x/y/c.png"):
        cv2.imwrite(str(root / name), smooth_frame(8, 8))
    items, missing = expand_inputs([str(root / "**" / "*.*"), str(root / "x" / "y" / "c.png")])
    assert not missing
    assert sorted(i.stem.as_posix() for i in items) == ["x/a.jpg", "x/a.png", "x/y/c"]
    items, _ = expand_inputs([str(root / "x")])
    assert sorted(i.stem.as_posix() for i in items) == ["a.jpg", "a.png", "y/c"]


def test_video_gives_a_depth_video_and_per_frame_files(onnx_model, tmp_path):
    video = tmp_path / "clips" / "walk.avi"
    video.parent.mkdir()
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    for i in range(4):
        writer.write(smooth_frame(64, 96, i))
    writer.release()
    out = tmp_path / "out"
    rc = main(
        ["--model", str(onnx_model), "--input", str(video.parent), "--out", str(out), "--quiet"]
        + ["--format", "png16", "--video-frames"]
    )
    assert rc == 0
    # H.264 where this OpenCV build writes it, else the named mp4v fallback
    videos = [p for p in (out / "walk.depth.mp4", out / "walk.depth.mp4v.mp4") if p.is_file()]
    assert len(videos) == 1, list(out.iterdir())
    cap = cv2.VideoCapture(str(videos[0]))
    frames = 0
    while cap.read()[0]:
        frames += 1
    assert frames == 4
    pngs = sorted(p.name for p in (out / "walk").iterdir())
    assert pngs == [f"walk_{i:06d}.depth.png" for i in range(4)]


def test_colorbar_and_pointcloud_helpers(tmp_path):
    assert [nice_step(10, n) for n in (5, 4, 10)] == [2.0, 2.5, 1.0]
    depth = np.full((120, 160), 2.0, np.float32)
    depth[0, 0] = np.nan
    image = colorbar_image(depth, 10.0)
    assert image.shape[0] == 120 and image.shape[1] > 160
    assert (image[0, 0] == 0).all()  # invalid pixels are black
    K = camera_matrix(120, 160)
    np.testing.assert_array_equal(K, intrinsics(120, 160))
    points, valid = backproject(depth, K)
    assert len(points) == depth.size - 1 and not valid[0, 0]
    n = write_ply(tmp_path / "p.ply", points)
    _, vertices = read_ply(tmp_path / "p.ply")
    assert n == len(vertices) and (vertices["red"] == 255).all()
    with pytest.raises(ValueError, match="not both"):
        camera_matrix(10, 10, intrinsics_px=(1, 1, 0, 0), hfov_deg=60)
    with pytest.raises(ValueError, match="field of view"):
        camera_matrix(10, 10, hfov_deg=180)
