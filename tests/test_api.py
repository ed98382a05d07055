"""`depthnet.api`: one estimator for a checkpoint and every kind of ONNX export, images of any
size and kind, batches, flip TTA, the network's raw depth, and no torch for ONNX models."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper
from PIL import Image

from depthnet.api import DepthEstimator, ImageError, load, to_bgr
from depthnet.calibration import LinearCorrection
from depthnet.checkpoint import model_checkpoint, save_checkpoint
from depthnet.errors import ModelInputError
from depthnet.export.exporter import export_onnx
from depthnet.inference import frame_to_tensor, predict_depth
from depthnet.models import build_model
from depthnet.runtime.frames import normalized_nchw
from depthnet.runtime.onnx_runtime import OnnxDepthModel, make_session, network_part
from depthnet.runtime.torch_runtime import TorchDepthModel

ROOT = Path(__file__).resolve().parents[1]
ODD_SIZES = [(100, 130), (481, 641)]  # neither side a multiple of 32
EXPORTS = {  # every ONNX input contract: float NCHW or uint8 frame, host or in-graph resizing
    "image": {},
    "image_resize": {"resize_to_multiple": True},
    "frame": {"embed_preprocessing": True},
    "frame_resize": {"embed_preprocessing": True, "resize_to_multiple": True},
}


def smooth_frame(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (0, 0), 2)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.manual_seed(0)
    net = build_model("depthnet_b0").eval()
    d = tmp_path_factory.mktemp("api")
    ckpt = save_checkpoint(d / "b0.pt", model_checkpoint(net))
    paths = {}
    for name, kw in EXPORTS.items():
        paths[name] = d / f"{name}.onnx"
        export_onnx(net, paths[name], **kw)
    return net, ckpt, paths


@pytest.mark.parametrize("size", ODD_SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_pytorch_and_every_onnx_export_agree_at_odd_sizes(models, size):
    """<= 1e-3 m between the checkpoint and each export, the uint8 frame models included: their
    frames are resized after normalisation, in float, like PyTorch (`network_part`), not
    re-quantised to 8 bits first."""
    net, ckpt, paths = models
    frame = smooth_frame(*size)
    torch_est = load(ckpt, precision="fp32", backend=None)
    ref = torch_est.predict(frame)
    assert ref.shape == size and ref.dtype == np.float32
    expected = predict_depth(net, frame_to_tensor(frame), resize_to_multiple=True)[0, 0].numpy()
    np.testing.assert_allclose(ref, expected, atol=1e-5)
    errors = {}
    for name, path in paths.items():
        est = load(path, precision="fp32", backend=None)
        assert isinstance(est.backend, OnnxDepthModel)
        depth = est.predict(frame)
        assert depth.shape == size and depth.dtype == np.float32
        errors[name] = float(np.abs(depth - ref).max())
    assert all(e <= 1e-3 for e in errors.values()), errors


def test_frame_model_runs_past_its_preprocessing_only_when_resizing(models):
    """A frame-input graph takes frames of its own size as they are (uint8) and others as the
    host-normalised float input of its network part, which computes what the whole graph does."""
    _, _, paths = models
    model = OnnxDepthModel(paths["frame"])
    x, size = model.prepare(smooth_frame(64, 96))
    assert x.dtype == np.uint8 and size == (64, 96)
    x, size = model.prepare(smooth_frame(100, 130))
    assert x.dtype == np.float32 and x.shape == (1, 3, 96, 128)
    part = network_part(onnx.load(str(paths["frame"])))
    session = make_session(part.SerializeToString())
    frame = smooth_frame(64, 96, seed=3)
    whole = model.session.run(None, {"frame": frame})[0]
    cut = session.run(None, {session.get_inputs()[0].name: normalized_nchw(frame, model._affine, (64, 96))})[
        0
    ]
    np.testing.assert_allclose(cut, whole, atol=1e-5)


def test_frame_model_without_the_onnx_package_falls_back_with_a_warning(models, monkeypatch, caplog):
    """The base install has onnxruntime but not onnx: the frame is then resized as uint8 (the
    earlier host rule), said once, and the prediction still comes back at the frame's size."""
    _, _, paths = models
    monkeypatch.setitem(sys.modules, "onnx", None)  # import onnx -> ImportError
    model = OnnxDepthModel(paths["frame"])
    with caplog.at_level("WARNING", logger="depthnet.runtime.onnx_runtime"):
        x, _ = model.prepare(smooth_frame(100, 130))
        depth = model.predict(smooth_frame(100, 130))
    assert x.dtype == np.uint8 and x.shape == (96, 128, 3) and depth.shape == (100, 130)
    assert sum("depthnet[export]" in r.getMessage() for r in caplog.records) == 1


def _tiny_frame_graph(extra_op: str | None = None):
    """A FramePreprocess-shaped graph whose output also reads the frame's shape, like
    torch.export graphs: depth = mean over channels of the normalised input + H (from Shape)."""
    nodes = [
        helper.make_node("Unsqueeze", ["frame", "axes0"], ["u"]),
        helper.make_node("Transpose", ["u"], ["t"], perm=[0, 3, 1, 2]),
        helper.make_node("Cast", ["t"], ["c"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["c", "scale"], ["m"]),
        helper.make_node(extra_op or "Add", ["m", "offset"], ["x"]),
        helper.make_node("ReduceMean", ["x"], ["r"], axes=[1], keepdims=1),
        helper.make_node("Shape", ["frame"], ["hw"], start=0, end=1),
        helper.make_node("Cast", ["hw"], ["hf"], to=TensorProto.FLOAT),
        helper.make_node("Add", ["r", "hf"], ["depth"]),
    ]
    inits = [
        helper.make_tensor("axes0", TensorProto.INT64, [1], [0]),
        helper.make_tensor("scale", TensorProto.FLOAT, [1, 3, 1, 1], [0.5, 0.25, 0.125]),
        helper.make_tensor("offset", TensorProto.FLOAT, [1, 3, 1, 1], [-1.0, 0.0, 1.0]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info("frame", TensorProto.UINT8, ["height", "width", 3])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, None)],
        inits,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def test_network_part_rewrites_the_frame_shape_and_refuses_other_graphs():
    proto = _tiny_frame_graph()
    frame = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    whole = make_session(proto.SerializeToString()).run(None, {"frame": frame})[0]
    part = network_part(proto)
    assert part is not None and [i.name for i in part.graph.input] == ["x"]
    x = frame.transpose(2, 0, 1)[None].astype(np.float32) * np.float32([0.5, 0.25, 0.125]).reshape(
        1, 3, 1, 1
    ) + np.float32([-1.0, 0.0, 1.0]).reshape(1, 3, 1, 1)
    cut = make_session(part.SerializeToString()).run(None, {"x": x})[0]
    np.testing.assert_allclose(cut, whole, atol=1e-6)  # Shape(frame)[0] = H read off (1, 3, H, W)
    assert network_part(_tiny_frame_graph(extra_op="Sub")) is None  # not the pre-processing's form


def test_openvino_network_part_rewrites_the_frame_shape_and_refuses_other_graphs(tmp_path):
    """OpenVINO's cut of the same graph (`depthnet.runtime.openvino_runtime.network_part`, which
    also serves IRs): a float (1, 3, H, W) input, ShapeOf(frame) read off it, the whole graph's
    output; a graph of another form is refused."""
    pytest.importorskip("openvino")
    from depthnet.runtime.openvino_runtime import network_part as ov_network_part
    from depthnet.runtime.openvino_runtime import shared_core

    core = shared_core()
    onnx.save(_tiny_frame_graph(), str(tmp_path / "tiny.onnx"))
    onnx.save(_tiny_frame_graph(extra_op="Sub"), str(tmp_path / "sub.onnx"))
    model = core.read_model(str(tmp_path / "tiny.onnx"))
    frame = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    whole = core.compile_model(model, "CPU")({0: frame})[0]
    part = ov_network_part(model)
    assert part is not None and part.inputs[0].get_element_type().get_type_name() == "f32"
    assert part.inputs[0].get_partial_shape().rank.get_length() == 4
    x = frame.transpose(2, 0, 1)[None].astype(np.float32) * np.float32([0.5, 0.25, 0.125]).reshape(
        1, 3, 1, 1
    ) + np.float32([-1.0, 0.0, 1.0]).reshape(1, 3, 1, 1)
    cut = core.compile_model(part, "CPU")({0: x})[0]
    np.testing.assert_allclose(cut, whole, atol=1e-6)  # H read off (1, 3, H, W)
    assert core.compile_model(model, "CPU")({0: frame})[0].shape == whole.shape  # the model is left whole
    assert ov_network_part(core.read_model(str(tmp_path / "sub.onnx"))) is None


def test_network_part_agreement_is_float_exact_and_int8_tolerant():
    """A float cut must match its whole graph to float rounding; an int8 one, whose roundings
    flip under tiny input changes, within a mean 2 %; a wrong cut is refused either way."""
    from depthnet.runtime.frames import network_part_agrees

    whole = np.linspace(1.0, 5.0, 64, dtype=np.float32).reshape(1, 1, 8, 8)
    assert network_part_agrees(whole, whole + 5e-5, "fp32")
    assert not network_part_agrees(whole, whole + 1e-3, "fp32")
    flips = whole.copy()
    flips[0, 0, ::2] += 0.05  # half the pixels a rounding step off
    assert network_part_agrees(whole, flips, "int8_nncf") and not network_part_agrees(whole, flips, "fp32")
    assert not network_part_agrees(whole, whole * 1.2, "int8_static")  # e.g. channels swapped
    assert not network_part_agrees(whole, whole[..., :4], "fp32")


def test_images_of_every_kind_give_the_same_depth(models, tmp_path):
    _, ckpt, paths = models
    est = load(paths["image"], precision="fp32", backend=None)
    bgr = smooth_frame(70, 100)
    ref = est.predict(bgr)
    cv2.imwrite(str(tmp_path / "img.png"), bgr)
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    np.testing.assert_array_equal(est.predict(tmp_path / "img.png"), ref)
    np.testing.assert_array_equal(est.predict(str(tmp_path / "img.png")), ref)
    np.testing.assert_array_equal(est.predict(rgb, color="rgb"), ref)
    np.testing.assert_array_equal(est.predict(Image.fromarray(rgb)), ref)
    np.testing.assert_array_equal(est(Image.fromarray(rgb).convert("RGBA")), ref)
    assert np.abs(est.predict(rgb) - ref).max() > 0  # the colour order matters
    grey = bgr[:, :, 1]
    np.testing.assert_array_equal(est.predict(grey), est.predict(np.repeat(grey[:, :, None], 3, axis=2)))
    bgra = np.dstack([bgr, np.full(bgr.shape[:2], 255, np.uint8)])
    np.testing.assert_array_equal(est.predict(bgra), ref)

    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    with pytest.raises(ImageError, match="not a readable image"):
        est.predict(tmp_path / "broken.jpg")
    with pytest.raises(ImageError, match="cannot read"):
        est.predict(tmp_path / "missing.png")
    with pytest.raises(ImageError, match="uint8"):
        est.predict(bgr.astype(np.float32) / 255)
    with pytest.raises(ImageError, match="not tensors"):
        est.predict(torch.zeros(3, 70, 100))
    with pytest.raises(ValueError, match="color must be one of"):
        est.predict(bgr, color="hsv")


def test_predict_batch_mixed_sizes_equals_predict(models):
    _, ckpt, paths = models
    images = [smooth_frame(64, 96, 1), smooth_frame(70, 100, 2), smooth_frame(64, 96, 3)]
    for est in (
        load(ckpt, precision="fp32", backend=None),
        load(paths["image"], precision="fp32", backend=None),
        load(paths["frame"], precision="fp32", backend=None),
    ):
        batch = est.predict_batch(images, batch_size=2)
        assert [d.shape for d in batch] == [(64, 96), (70, 100), (64, 96)]
        for image, depth in zip(images, batch):
            np.testing.assert_allclose(depth, est.predict(image), atol=1e-5)


def test_flip_tta_is_the_inference_paths_on_every_backend(models):
    net, ckpt, paths = models
    frame = smooth_frame(70, 100)
    ref = predict_depth(net, frame_to_tensor(frame), flip_tta=True, resize_to_multiple=True)[0, 0].numpy()
    torch_est = load(ckpt, flip_tta=True, precision="fp32", backend=None)
    np.testing.assert_allclose(torch_est.predict(frame), ref, atol=1e-5)
    plain = torch_est.predict(frame, flip_tta=False)
    assert np.abs(plain - ref).max() > 1e-4  # TTA changes the map
    for path in paths.values():
        np.testing.assert_allclose(
            load(path, precision="fp32", backend=None).predict(frame, flip_tta=True), ref, atol=1e-3
        )


def test_predict_returns_the_networks_depth_for_a_model_exported_with_a_correction(models, tmp_path):
    """The correction D_c = c_o + c_s * D is one of read-out distances: `predict` gives the raw map,
    whether the export put the correction in the graph or only in the metadata."""
    net, _, paths = models
    corrected = tmp_path / "corrected.onnx"
    export_onnx(net, corrected, correction=LinearCorrection(0.25, 1.5))
    frame = smooth_frame(64, 96)
    raw = load(paths["image"], precision="fp32", backend=None).predict(frame)
    assert load(corrected, precision="fp32", backend=None).meta.correction is not None
    np.testing.assert_allclose(load(corrected, precision="fp32", backend=None).predict(frame), raw, atol=1e-5)
    np.testing.assert_allclose(
        load(corrected, precision="fp32", backend=None).predict_batch([frame, frame])[1], raw, atol=1e-5
    )


def test_load_dispatch_devices_and_precisions(models, tmp_path):
    net, ckpt, paths = models
    est = load(ckpt, precision="fp32", backend=None)
    assert isinstance(est, DepthEstimator) and isinstance(est.backend, TorchDepthModel)
    assert est.max_depth == net.config.max_depth and est.meta.model_name == "depthnet_b0"
    assert "PyTorch cpu fp32" in est.providers and "depthnet_b0" in repr(est)
    assert isinstance(load(net, precision="fp32", backend=None).backend, TorchDepthModel)
    bf16 = load(ckpt, precision="bf16")
    frame = smooth_frame(64, 96)
    rel = np.mean(np.abs(bf16.predict(frame) - est.predict(frame)) / est.predict(frame))
    assert 0 < rel < 0.01
    assert load(paths["image"], precision="fp32").path == paths["image"]
    with pytest.raises(FileNotFoundError, match="no fp16 variant"):
        load(paths["image"], precision="fp16")
    variant = paths["image"].with_name("image.fp16.onnx")
    variant.write_bytes(paths["image"].read_bytes())  # stands in for the exported fp16 variant
    assert load(paths["image"], precision="fp16").path == variant
    with pytest.raises(ValueError, match="not available for ONNX variants"):
        load(paths["image"], precision="bf16", backend="onnxruntime")
    with pytest.raises(ValueError, match="ONNX model runs on cpu, cuda or tensorrt"):
        load(paths["image"], device="cuda:1", precision="fp32", backend=None)
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "missing.onnx", precision="fp32", backend=None)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load(tmp_path / "missing.pt", precision="fp32", backend=None)
    with pytest.raises(ValueError, match="max_side"):
        load(ckpt, max_side=8, precision="fp32", backend=None)


def test_a_saved_model_folder_goes_through_from_pretrained(models, tmp_path, monkeypatch):
    from depthnet.models import pretrained

    net, ckpt, _ = models
    folder = tmp_path / "saved"
    folder.mkdir()
    seen = []
    monkeypatch.setattr(pretrained, "from_pretrained", lambda path: seen.append(path) or net)
    est = load(folder, flip_tta=True, precision="fp32", backend=None)
    assert seen == [folder] and isinstance(est.backend, TorchDepthModel) and est.path == folder
    frame = smooth_frame(64, 96)
    np.testing.assert_allclose(
        est.predict(frame),
        load(ckpt, flip_tta=True, precision="fp32", backend=None).predict(frame),
        atol=1e-6,
    )


def test_max_side_shrinks_the_network_input_and_returns_the_input_size(models):
    _, ckpt, _ = models
    frame = smooth_frame(128, 192)
    small = load(ckpt, max_side=96, precision="fp32", backend=None)
    depth = small.predict(frame)
    assert depth.shape == (128, 192)
    shrunk = cv2.resize(frame, (96, 64), interpolation=cv2.INTER_AREA)
    expected = cv2.resize(
        load(ckpt, precision="fp32", backend=None).predict(shrunk), (192, 128), interpolation=cv2.INTER_LINEAR
    )
    np.testing.assert_allclose(depth, expected, atol=1e-5)


def test_to_bgr_refuses_what_is_not_an_image():
    with pytest.raises(ImageError, match="expected an image path"):
        to_bgr([1, 2, 3])
    with pytest.raises(ImageError, match="not an image"):
        to_bgr(np.zeros((4, 4, 2), np.uint8))


CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import depthnet.api, depthnet.predict.images

    model, image, out = sys.argv[1:]
    est = depthnet.api.load(model)  # auto: still torch-free
    depth = est.predict(np.full((50, 70, 3), 128, np.uint8), flip_tta=True)
    rc = depthnet.predict.images.main(["--model", model, "--input", image, "--out", out, "--quiet",
                                       "--format", "png16,npy,color,ply"])
    print(json.dumps({"shape": list(depth.shape), "rc": rc, "torch": "torch" in sys.modules}))
    """
)


def test_api_and_predict_on_an_onnx_model_never_import_torch(models, tmp_path):
    _, _, paths = models
    image = tmp_path / "img.png"
    cv2.imwrite(str(image), smooth_frame(50, 70))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    child = subprocess.run(
        [sys.executable, "-c", CHILD, str(paths["frame"]), str(image), str(tmp_path / "out")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert child.returncode == 0, child.stderr
    result = json.loads(child.stdout.strip().splitlines()[-1])
    assert result == {"shape": [50, 70], "rc": 0, "torch": False}
    assert (tmp_path / "out" / "img.ply").is_file()


@pytest.mark.parametrize("export", list(EXPORTS))
def test_openvino_backend_agrees_with_onnx_runtime_at_odd_sizes(models, export, tmp_path):
    """``load(..., backend="openvino")`` (and ``depthnet predict --backend openvino``): the same
    depth as ONNX Runtime at sizes that are not multiples of 32, each image at its own size; a
    uint8 frame model's frames too, resized after normalisation (its `network_part`)."""
    pytest.importorskip("openvino")
    from depthnet.predict.images import main as predict_main
    from depthnet.runtime.openvino_runtime import OpenVinoDepthModel

    _, _, paths = models
    ort_est, ov_est = (
        load(paths[export], precision="fp32", backend=None),
        load(paths[export], precision="fp32", backend="openvino"),
    )
    assert isinstance(ov_est.backend, OpenVinoDepthModel) and ov_est.providers[0].startswith("OpenVINO")
    frames = [smooth_frame(*size, seed=i) for i, size in enumerate(ODD_SIZES)]
    for frame, a, b in zip(frames, ort_est.predict_batch(frames), ov_est.predict_batch(frames)):
        assert b.shape == frame.shape[:2] and b.dtype == np.float32
        assert float(np.abs(a - b).max()) <= 1e-3
    with pytest.raises(ModelInputError, match="torch backend runs depthnet checkpoints"):
        load(paths[export], backend="torch")
    image = tmp_path / "in.png"
    cv2.imwrite(str(image), frames[0])
    out = tmp_path / "out"
    argv = ["--model", str(paths[export]), "--backend", "openvino", "--precision", "fp32"]
    argv += ["--input", str(image), "--out", str(out)]
    assert predict_main([*argv, "--format", "npy", "--quiet"]) == 0
    np.testing.assert_allclose(np.load(out / "in.depth.npy"), ov_est.predict(frames[0]), atol=1e-5)
