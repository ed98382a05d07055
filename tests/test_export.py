"""ONNX export (configs/export.yaml composed for real, shrunk to depthnet_b0 and small inputs):
parity with the PyTorch inference path at two sizes, the metadata contract, embedded
pre-processing, the correction stored in the metadata (the graph outputs the raw depth), both
exporters, reduced-precision error reporting."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from hydra import compose, initialize_config_dir

from depthnet.calibration import LinearCorrection
from depthnet.camera import fit_size
from depthnet.checkpoint import model_checkpoint, save_checkpoint
from depthnet.errors import ModelInputError, ParityError, ProviderUnavailableError
from depthnet.export.exporter import export_onnx, run_export
from depthnet.export.graph import round_to_multiple
from depthnet.export.variants import format_precision_table, sample_frames
from depthnet.inference import FramePreprocess, frame_to_tensor, predict_depth
from depthnet.models import build_model
from depthnet.runtime.contract import DeployMetadata, config_sha256, read_metadata
from depthnet.runtime.onnx_runtime import OnnxDepthModel, make_session

ROOT = Path(__file__).resolve().parents[1]
SIZES = [[64, 96], [96, 128]]


def export_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("export", overrides=list(overrides))


@pytest.fixture(scope="module")
def b0(tmp_path_factory):
    torch.manual_seed(0)
    model = build_model("depthnet_b0").eval()
    path = tmp_path_factory.mktemp("ckpt") / "b0.pt"
    save_checkpoint(path, model_checkpoint(model))
    return model, path


@pytest.fixture(scope="module")
def fp32_export(b0, tmp_path_factory):
    """The default export (torchscript, float NCHW input) of the B0 checkpoint through the real config."""
    _, ckpt = b0
    out = tmp_path_factory.mktemp("onnx") / "b0.onnx"
    cfg = export_cfg(f"ckpt_path={ckpt}", f"output={out}", f"parity.sizes={json.dumps(SIZES)}")
    lines: list[str] = []
    report = run_export(cfg, echo=lines.append)
    return out, report, lines


def test_round_to_multiple_matches_fit_size():
    for n in range(17, 400):
        assert round_to_multiple(n) == fit_size(n, n)[0], n


def test_export_parity_two_sizes_and_checker(fp32_export):
    out, report, lines = fp32_export
    assert out.is_file() and not out.with_name(out.name + ".tmp").exists()
    assert report.checked and report.parity_ok
    assert [(r["height"], r["width"]) for r in report.parity] == [tuple(s) for s in SIZES]
    assert [r["batch"] for r in report.parity] == [1, 2]  # the second size exercises the dynamic batch
    assert all(r["max_abs_m"] <= 1e-3 for r in report.parity)
    assert any("parity 64x96" in line and "ok" in line for line in lines)
    onnx.checker.check_model(onnx.load(str(out)), full_check=True)
    proto = onnx.load(str(out))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert any(n.op_type == "LayerNormalization" for n in proto.graph.node)
    inp = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).get_inputs()[0]
    assert (
        inp.name == "image" and inp.type == "tensor(float)" and inp.shape == ["batch", 3, "height", "width"]
    )


def test_metadata_contract(fp32_export, b0):
    model, ckpt = b0
    out, _, _ = fp32_export
    props = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    expected_keys = {
        "model_name",
        "arch",
        "encoder",
        "max_depth",
        "input_mean",
        "input_std",
        "color_order",
        "input_layout",
        "input_dtype",
        "input_name",
        "output_name",
        "embedded_preprocessing",
        "resize_in_graph",
        "size_multiple",
        "correction_embedded",
        "correction_c_o",
        "correction_c_s",
        "config_sha256",
        "model_config",
        "depthnet_version",
        "exporter",
        "opset",
        "precision",
        "checkpoint",
        "checkpoint_sha256",
    }
    assert expected_keys <= set(props)
    assert props["model_name"] == "depthnet_b0" and props["encoder"] == "mit_b0"
    assert float(props["max_depth"]) == model.config.max_depth
    assert json.loads(props["input_mean"]) == list(model.config.input_mean)
    assert json.loads(props["input_std"]) == list(model.config.input_std)
    assert (
        props["color_order"] == "RGB"
        and props["input_layout"] == "NCHW"
        and props["input_dtype"] == "float32"
    )
    assert props["embedded_preprocessing"] == "false" and props["correction_embedded"] == "false"
    assert (
        props["correction_c_o"] == "" and props["exporter"] == "torchscript" and props["precision"] == "fp32"
    )
    assert props["config_sha256"] == config_sha256(model.config.to_dict())
    assert json.loads(props["model_config"]) == model.config.to_dict()
    assert props["checkpoint"] == ckpt.name
    import depthnet

    assert props["depthnet_version"] == depthnet.__version__
    meta = read_metadata(out)
    assert meta.input_mean == tuple(model.config.input_mean) and meta.correction is None
    with pytest.raises(ModelInputError, match="max_depth"):
        DeployMetadata.from_props({k: v for k, v in props.items() if k != "max_depth"})


def test_embedded_preprocessing_and_stored_correction(b0, tmp_path):
    """uint8 BGR frame input == FramePreprocess + model; the calibration goes into the metadata
    only (the runner corrects the read-out distances with it), never into the graph output."""
    model, ckpt = b0
    calib = tmp_path / "calib.yaml"
    LinearCorrection(0.25, 1.1).to_yaml(calib)
    out = tmp_path / "frame.onnx"
    cfg = export_cfg(
        f"ckpt_path={ckpt}",
        f"output={out}",
        "embed_preprocessing=true",
        "resize_to_multiple=true",
        f"calibration={calib}",
        "parity.sizes=[[64,96],[72,100]]",
    )
    report = run_export(cfg, echo=lambda s: None)
    assert report.parity_ok
    meta = read_metadata(out)
    assert meta.embedded_preprocessing and meta.resize_in_graph and not meta.correction_embedded
    assert (meta.correction_c_o, meta.correction_c_s) == (0.25, 1.1)
    assert meta.correction == LinearCorrection(0.25, 1.1) and not meta.correction_in_graph
    assert (meta.input_name, meta.input_dtype, meta.input_layout, meta.color_order) == (
        "frame",
        "uint8",
        "HWC",
        "BGR",
    )
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].shape == ["height", "width", 3]
    rng = np.random.default_rng(1)
    pre = FramePreprocess(model.config.input_mean, model.config.input_std)
    for h, w in ((64, 96), (70, 100)):
        frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        got = sess.run(None, {"frame": frame})[0]
        assert got.shape == (1, 1, h, w)
        with torch.no_grad():
            if (h, w) == (64, 96):  # the explicit chain: FramePreprocess + network, raw depth
                ref = model(pre(torch.from_numpy(frame)))
            else:  # the inference path with resizing to a multiple of 32 and back
                ref = predict_depth(model, frame_to_tensor(frame), resize_to_multiple=True)
        assert np.abs(got - ref.numpy()).max() <= 1e-3


def test_in_graph_resizing_model_takes_frames_with_a_side_of_16_px_or_less(b0, tmp_path):
    """The graph rounds each side to the nearest multiple of 32, which is 0 for sides <= 16:
    such frames are resized on the host to 32 first, like `fit_size`, and the depth comes back
    at the frame's size."""
    model, ckpt = b0
    out = tmp_path / "frame.onnx"
    run_export(
        export_cfg(
            f"ckpt_path={ckpt}",
            f"output={out}",
            "embed_preprocessing=true",
            "resize_to_multiple=true",
            "parity.sizes=[[64,96]]",
        ),
        echo=lambda s: None,
    )
    onnx_model = OnnxDepthModel(out)
    frame = np.random.default_rng(0).integers(0, 256, (16, 96, 3), dtype=np.uint8)
    assert onnx_model.model_size(16, 96) == (32, 96) and onnx_model.model_size(17, 96) == (17, 96)
    depth = onnx_model.predict(frame)
    assert depth.shape == (16, 96) and np.isfinite(depth).all() and (depth > 0).all()


def test_corrupt_onnx_file_is_a_clear_model_error(fp32_export, tmp_path):
    out, _, _ = fp32_export
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(out.read_bytes()[:100_000])
    text = tmp_path / "text.onnx"
    text.write_text("not a model")
    for path in (truncated, text):
        with pytest.raises(ModelInputError, match=f"{path}: cannot load as an ONNX model"):
            OnnxDepthModel(path)


def test_unknown_precision_fails_before_the_export(b0, tmp_path):
    _, ckpt = b0
    out = tmp_path / "m.onnx"
    with pytest.raises(ValueError, match=r"precisions: unknown \['int4'\]"):
        run_export(
            export_cfg(f"ckpt_path={ckpt}", f"output={out}", "precisions=[fp16,int4]"), echo=lambda s: None
        )
    assert list(tmp_path.iterdir()) == []


def test_failed_check_leaves_no_model_behind(b0, tmp_path, monkeypatch):
    import onnx

    import depthnet.export.exporter as export_module

    def broken_check(path):
        raise onnx.checker.ValidationError("simulated checker failure")

    monkeypatch.setattr(export_module, "check_onnx", broken_check)
    _, ckpt = b0
    out = tmp_path / "m.onnx"
    with pytest.raises(export_module.ExportError, match="simulated checker failure"):
        run_export(export_cfg(f"ckpt_path={ckpt}", f"output={out}"), echo=lambda s: None)
    assert list(tmp_path.iterdir()) == []  # neither m.onnx nor m.onnx.tmp


def test_calibration_frames_are_the_unaugmented_train_frames():
    """int8_static calibrates on full camera frames: the train split without its augmentation
    (random flip, colour jitter, CutDepth) reads the same image every time."""
    from depthnet.data import build_dataset

    data_cfg = export_cfg("ckpt_path=x").data
    plain = build_dataset(data_cfg, "train", augment=False)
    first = plain[0]["image"]
    assert torch.equal(first, plain[0]["image"]) and tuple(first.shape[-2:]) == (480, 640)
    augmented = build_dataset(data_cfg, "train")
    assert any(not torch.equal(augmented[0]["image"], first) for _ in range(4))


def test_parity_failure_raises_and_keeps_model(b0, tmp_path):
    _, ckpt = b0
    out = tmp_path / "m.onnx"
    cfg = export_cfg(
        f"ckpt_path={ckpt}", f"output={out}", "parity.sizes=[[64,64]]", "parity.atol=-1", "check=false"
    )
    with pytest.raises(ParityError, match="parity_failed"):
        run_export(cfg, echo=lambda s: None)
    assert not out.exists() and (tmp_path / "m.parity_failed.onnx").is_file()


def test_cli_exit_codes(b0, tmp_path):
    _, ckpt = b0
    out = tmp_path / "cli.onnx"
    cmd = [
        sys.executable,
        str(ROOT / "export" / "onnx_export.py"),
        f"ckpt_path={ckpt}",
        f"output={out}",
        "parity.sizes=[[64,64]]",
    ]
    ok = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "max |ORT - PyTorch|" in ok.stdout and out.is_file()
    assert not (tmp_path / "outputs").exists() and not (tmp_path / ".hydra").exists()  # no hydra run folders
    bad = subprocess.run(
        cmd + ["parity.atol=-1", "check=false"], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert bad.returncode == 1 and "parity check failed" in bad.stderr


@pytest.mark.slow
def test_dynamo_exporter_parity(b0, tmp_path):
    """torch.export-based exporter (~20-30 s for B0 on 2 cores): same contract, parity at two sizes."""
    _, ckpt = b0
    out = tmp_path / "dynamo.onnx"
    cfg = export_cfg(
        f"ckpt_path={ckpt}", f"output={out}", "exporter=dynamo", f"parity.sizes={json.dumps(SIZES)}"
    )
    report = run_export(cfg, echo=lambda s: None)
    assert report.parity_ok and len(report.parity) == 2
    meta = read_metadata(out)
    assert meta.exporter == "dynamo" and meta.opset >= 17
    assert ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).get_inputs()[0].shape == [
        "batch",
        3,
        "height",
        "width",
    ]


def test_reduced_precision_error_report(b0, tmp_path, monkeypatch):
    """fp16 / int8 variants through the real config: calibration and error frames from the
    data config (synthetic by default, read without augmentation), errors printed and
    returned, metadata updated."""
    import depthnet.data

    real_build, built = depthnet.data.build_dataset, []

    def recording_build(cfg, split, **kw):
        built.append((split, kw.get("augment", True)))
        return real_build(cfg, split, **kw)

    monkeypatch.setattr(depthnet.data, "build_dataset", recording_build)
    _, ckpt = b0
    out = tmp_path / "rp.onnx"
    cfg = export_cfg(
        f"ckpt_path={ckpt}",
        f"output={out}",
        "parity.enabled=false",
        "check=false",
        "precisions=[fp16,int8_dynamic,int8_static]",
        "quantization.size=[64,96]",
        "data.height=64",
        "data.width=96",
        "quantization.calibration_frames=1",
        "quantization.eval_frames=1",
    )
    lines: list[str] = []
    results = run_export(cfg, echo=lines.append).precisions
    assert set(results) == {"fp16", "int8_dynamic", "int8_static"}
    assert built == [("train", False), ("val", False)]  # int8_static calibration on full, unaugmented frames
    frame = sample_frames(1, 64, 96, seed=3)[0]
    for name, r in results.items():
        assert "error" not in r, r.get("error")
        for key in ("abs_rel", "delta_1.25", "max_abs", "mean_abs"):
            assert math.isfinite(r[key]), (name, key)
        assert 0.0 <= r["delta_1.25"] <= 1.0 and r["nonfinite"] == 0
        assert Path(r["path"]) == out.with_name(f"rp.{name}.onnx")
        assert read_metadata(r["path"]).precision == name
        # the variants run through the same metadata-driven path as the fp32 model
        assert OnnxDepthModel(r["path"]).predict(frame).shape == (64, 96)
    table = format_precision_table(results)
    assert "int8_static" in table and "abs rel vs fp32" in table
    assert any("synthetic val frames" in line for line in lines) and table in lines
    # the int8_static error record that `auto` reads, with the variant's speed on this CPU class
    from depthnet.runtime.auto import error_record_path
    from depthnet.runtime.cpu import detect

    record = json.loads(error_record_path(results["int8_static"]["path"]).read_text())
    assert record["abs_rel"] == pytest.approx(results["int8_static"]["abs_rel"])
    speed = record["speed"]
    assert speed["cpu_class"] == detect().class_label and speed["float"] == "onnxruntime fp32"
    assert speed["int8_ms"] > 0 and speed["float_ms"] > 0
    assert record["measured_on"] == {"cpu_class": detect().class_label, "int8_dot": detect().int8_dot}
    from depthnet.runtime.contract import file_sha256

    assert record["model_sha256"] == file_sha256(out)  # the fp32 file it was measured against


def test_unavailable_provider_is_a_clear_error(fp32_export):
    out, _, _ = fp32_export
    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("CUDA provider present")
    with pytest.raises(ProviderUnavailableError, match="not available"):
        make_session(out, "cuda")
    with pytest.raises(ValueError, match="provider must be one of"):
        make_session(out, "npu")


def test_torch_depth_model_is_the_shared_inference_path(tmp_path):
    from depthnet.runtime.loader import open_model
    from depthnet.runtime.torch_runtime import TorchDepthModel

    torch.manual_seed(0)
    net = build_model("depthnet_b0").eval()
    ckpt = save_checkpoint(tmp_path / "m.pt", model_checkpoint(net))
    frame = (np.random.default_rng(0).random((70, 100, 3)) * 255).astype(np.uint8)  # not multiples of 32

    fp32 = open_model(ckpt, backend=None, precision=None)
    assert (
        isinstance(fp32, TorchDepthModel)
        and fp32.meta.model_name == "depthnet_b0"
        and fp32.meta.precision == "fp32"
    )
    assert fp32.meta.correction is None and fp32.providers == ["PyTorch cpu fp32"]
    depth = fp32.predict(frame)
    expected = predict_depth(net, frame_to_tensor(frame), resize_to_multiple=True)[0, 0].numpy()
    assert depth.shape == (70, 100) and depth.dtype == np.float32
    np.testing.assert_array_equal(depth, expected)

    bf16 = TorchDepthModel(net, "bf16")
    assert next(net.parameters()).dtype == torch.float32  # the caller's network is not cast
    got = bf16.predict(frame)
    rel = float(np.mean(np.abs(got - expected) / expected))
    assert got.dtype == np.float32 and 0 < rel < 0.01
    x, size = bf16.prepare(frame)
    assert size == fit_size(70, 100) and x.dtype == torch.bfloat16 and bf16.run(x).shape == (1, 1, *size)

    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        open_model(tmp_path / "missing.pt", backend=None, precision=None)
    with pytest.raises(ValueError, match="unknown precision"):
        TorchDepthModel(net, "int8")
    with pytest.raises(ValueError, match="is for ONNX models"):
        open_model(ckpt, device="tensorrt", backend=None, precision=None)
    onnx_path = tmp_path / "m.onnx"
    export_onnx(net, onnx_path)
    assert isinstance(open_model(onnx_path, backend=None, precision=None), OnnxDepthModel)
    with pytest.raises(ValueError, match="precision is chosen at export"):
        open_model(onnx_path, precision="bf16", backend=None)
