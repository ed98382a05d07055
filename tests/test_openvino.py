"""The OpenVINO backend (depthnet.runtime.openvino_runtime) and NNCF int8 (depthnet.export.nncf_quant):
parity with ONNX Runtime, bf16 error, the compiled-model cache, static / dynamic shapes, the
backend dispatch, the export-time parity and the ground station on --backend openvino.
Random-init MiT-B0 at 64x96 (the error of int8 on trained weights is measured in docs/runtime.md)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

pytest.importorskip("openvino")

from depthnet.checkpoint import model_checkpoint, save_checkpoint  # noqa: E402
from depthnet.errors import ModelInputError, ParityError  # noqa: E402
from depthnet.export.exporter import export_onnx, run_export  # noqa: E402
from depthnet.export.variants import depth_error, sample_frames  # noqa: E402
from depthnet.models import build_model  # noqa: E402
from depthnet.runtime.loader import default_backend, open_model  # noqa: E402
from depthnet.runtime.onnx_runtime import OnnxDepthModel  # noqa: E402
from depthnet.runtime.openvino_runtime import (  # noqa: E402
    OpenVinoDepthModel,
    default_cache_dir,
    openvino_parity,
    shared_core,
)

ROOT = Path(__file__).resolve().parents[1]
H, W = 64, 96


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return build_model("depthnet_b0").eval()


@pytest.fixture(scope="module")
def onnx_models(net, tmp_path_factory):
    d = tmp_path_factory.mktemp("ov")
    plain, frame = d / "plain.onnx", d / "frame.onnx"
    export_onnx(net, plain)
    export_onnx(net, frame, embed_preprocessing=True)
    return plain, frame


def frames(n: int, split: str = "test", h: int = H, w: int = W) -> list[np.ndarray]:
    return sample_frames(n, h, w, split=split)


def test_fp32_parity_with_onnx_runtime_and_bf16_error(onnx_models, tmp_path):
    plain, frame_model = onnx_models
    for path in (plain, frame_model):
        ort_model = OnnxDepthModel(path)
        for shape in ("static", "dynamic"):
            ov_model = OpenVinoDepthModel(path, "fp32", shape=shape, size=(H, W), cache_dir=tmp_path / "c")
            assert ov_model.inference_precision == "f32"  # set explicitly: bf16 is the default on AMX CPUs
            for f in frames(2):
                ref, got = ort_model.predict(f), ov_model.predict(f)
                assert got.shape == ref.shape == (H, W) and got.dtype == np.float32
                assert float(np.max(np.abs(got - ref))) <= 1e-4
    # bf16 (needs a CPU with AMX / AVX-512-BF16): the error is measured and bounded
    if "BF16" not in shared_core().get_property("CPU", "OPTIMIZATION_CAPABILITIES"):
        pytest.skip("this CPU has no bf16 support: OpenVINO bf16 is refused (ProviderUnavailableError)")
    bf16 = OpenVinoDepthModel(plain, "bf16", size=(H, W), cache_dir=tmp_path / "c")
    assert bf16.inference_precision == "bf16" and bf16.meta.precision == "bf16"
    ref_model = OnnxDepthModel(plain)
    errors = [depth_error(ref_model.predict(f), bf16.predict(f)) for f in frames(2)]
    assert all(e["nonfinite"] == 0 and 0 < e["abs_rel"] < 0.01 for e in errors), errors


def test_compiled_model_is_cached_per_precision(onnx_models, tmp_path):
    plain, _ = onnx_models
    cache = tmp_path / "cache"
    first = OpenVinoDepthModel(plain, "fp32", size=(H, W), cache_dir=cache)
    assert not first.loaded_from_cache and first.cache_dir == cache / "cpu_fp32"
    assert any(name.endswith(".blob") for name in os.listdir(first.cache_dir))
    second = OpenVinoDepthModel(plain, "fp32", size=(H, W), cache_dir=cache)
    assert second.loaded_from_cache
    f = frames(1)[0]
    np.testing.assert_array_equal(first.predict(f), second.predict(f))
    # OpenVINO's cache key leaves out the precision hint: a bf16 compile that loaded the fp32
    # blob would return NaN. Each precision has its own folder, so bf16 stays finite.
    bf16 = OpenVinoDepthModel(plain, "bf16", size=(H, W), cache_dir=cache)
    assert bf16.cache_dir == cache / "cpu_bf16" and not bf16.loaded_from_cache
    assert np.isfinite(bf16.predict(f)).all()
    # the default cache lies next to the model; cache=False writes none
    assert OpenVinoDepthModel(plain, size=(H, W)).cache_dir == default_cache_dir(plain) / "cpu_fp32"
    assert OpenVinoDepthModel(plain, size=(H, W), cache=False).cache_dir is None


def test_static_and_dynamic_shapes(onnx_models):
    plain, _ = onnx_models
    lazy = OpenVinoDepthModel(plain, size=None, cache=False)  # static, compiled at the first frame
    assert lazy.compiled is None and "first frame" in lazy.providers[0]
    ref = OnnxDepthModel(plain)
    f = frames(1)[0]
    np.testing.assert_allclose(lazy.predict(f), ref.predict(f), atol=1e-4)
    assert lazy.static_size == (H, W) and "static 64x96" in lazy.providers[0]
    other = frames(1, h=96, w=128)[0]  # another size is resized to the compiled one, the depth back
    assert lazy.model_size(96, 128) == (H, W) and lazy.predict(other).shape == (96, 128)
    dynamic = OpenVinoDepthModel(plain, shape="dynamic", cache=False)
    assert dynamic.static_size is None and dynamic.model_size(70, 100) == (64, 96)
    np.testing.assert_allclose(dynamic.predict(other), ref.predict(other), atol=1e-4)
    x = np.random.default_rng(0).standard_normal((2, 3, 96, 128)).astype(np.float32)  # batch 2, dynamic
    assert dynamic.run(x).shape == (2, 1, 96, 128)
    with pytest.raises(ValueError, match="shape must be one of"):
        OpenVinoDepthModel(plain, shape="ragged")
    with pytest.raises(ValueError, match="OpenVINO precision must be one of"):
        OpenVinoDepthModel(plain, "int8", cache=False)


def test_backend_dispatch_and_errors(onnx_models, net, tmp_path):
    plain, _ = onnx_models
    assert [default_backend(p) for p in ("m.onnx", "m.int8_nncf.xml", "best.pt")] == [
        "onnxruntime",
        "openvino",
        "torch",
    ]
    model = open_model(plain, backend="openvino", precision="fp32", size=(H, W), cache_dir=tmp_path)
    assert isinstance(model, OpenVinoDepthModel) and model.providers[0].startswith("OpenVINO")
    assert isinstance(open_model(plain, backend=None, precision=None), OnnxDepthModel)
    with pytest.raises(ValueError, match="runs on the CPU"):
        open_model(plain, backend="openvino", device="cuda", precision=None)
    with pytest.raises(ValueError, match="not exported models"):
        open_model(plain, backend="torch", precision=None)
    ckpt = save_checkpoint(tmp_path / "m.pt", model_checkpoint(net))
    with pytest.raises(ValueError, match="runs exported models"):
        open_model(ckpt, backend="openvino", precision=None)
    with pytest.raises(ValueError, match="backend must be one of"):
        open_model(plain, backend="tflite", precision=None)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelInputError, match="cannot load with OpenVINO"):
        OpenVinoDepthModel(bad)
    import onnx

    proto = onnx.load(str(plain))
    del proto.metadata_props[:]
    stripped = tmp_path / "stripped.onnx"
    onnx.save(proto, str(stripped))
    with pytest.raises(ModelInputError, match="not a depthnet export"):
        OpenVinoDepthModel(stripped, cache=False)


def export_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("export", overrides=list(overrides))


def test_export_checks_openvino_parity(net, tmp_path):
    ckpt = save_checkpoint(tmp_path / "m.pt", model_checkpoint(net))
    out = tmp_path / "m.onnx"
    lines: list[str] = []
    cfg = export_cfg(f"ckpt_path={ckpt}", f"output={out}", "parity.sizes=[[64,96]]")
    report = run_export(cfg, model=net, echo=lines.append)
    assert [(r["height"], r["width"], r["ok"]) for r in report.openvino_parity] == [(64, 96, True)]
    assert report.openvino_parity[0]["max_abs_m"] <= 1e-4
    assert any(line.startswith("parity 64x96 batch 1: max |OpenVINO fp32 - ORT|") for line in lines)
    off: list[str] = []
    cfg = export_cfg(f"ckpt_path={ckpt}", f"output={out}", "parity.sizes=[[64,96]]", "parity.openvino=false")
    assert run_export(cfg, model=net, echo=off.append).openvino_parity == []
    assert not any("OpenVINO" in line for line in off)
    rows = openvino_parity(out, OnnxDepthModel(out).meta, [[64, 96], [96, 128]], atol=1e-4)
    assert [r["batch"] for r in rows] == [1, 2] and all(r["ok"] for r in rows)  # the dynamic batch too


def test_openvino_parity_failure_fails_the_export(net, tmp_path, monkeypatch):
    import depthnet.export.exporter as exporter

    def disagree(onnx_path, meta, parity_cfg, echo, provider="cpu"):
        return [{"height": 64, "width": 96, "batch": 1, "max_abs_m": 0.5, "ok": False, "ov_ms": 1.0}]

    monkeypatch.setattr(exporter, "report_openvino_parity", disagree)
    ckpt = save_checkpoint(tmp_path / "m.pt", model_checkpoint(net))
    out = tmp_path / "m.onnx"
    cfg = export_cfg(f"ckpt_path={ckpt}", f"output={out}", "parity.sizes=[[64,96]]", "parity.openvino=true")
    with pytest.raises(ParityError, match="OpenVINO parity check failed"):
        run_export(cfg, model=net, echo=lambda _: None)
    assert not out.exists() and (tmp_path / "m.parity_failed.onnx").is_file()
    cfg = export_cfg(f"ckpt_path={ckpt}", f"output={out}", "parity.sizes=[[64,96]]", "parity.openvino=maybe")
    with pytest.raises(ValueError, match="parity.openvino must be true, false or auto"):
        run_export(cfg, model=net, echo=lambda _: None)


def test_ground_station_on_openvino(onnx_models, tmp_path, capsys):
    from depthnet.station.cli import main

    plain, _ = onnx_models
    out = tmp_path / "out.jsonl"
    argv = [
        "--model",
        str(plain),
        "--backend",
        "openvino",
        "--source",
        "synthetic",
        "--synthetic-size",
        "64x96",
    ]
    rc = main([*argv, "--max-frames", "3", "--out", str(out), "--log-every", "0"])
    assert rc == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(lines) == 3 and all(
        b["distance"] is None or b["distance"] > 0 for ln in lines for b in ln["boxes"]
    )
    assert "OpenVINO" in capsys.readouterr().err
    assert main([*argv, "--provider", "cuda", "--max-frames", "1"]) == 2


def test_nncf_int8_runs_and_reports_its_error(onnx_models, tmp_path):
    pytest.importorskip("nncf")
    from depthnet.export.nncf_quant import format_nncf_table, make_nncf_variants, nncf_variant_path
    from depthnet.runtime.auto import measured_on as auto_measured_on
    from depthnet.runtime.contract import file_sha256
    from depthnet.runtime.cpu import detect

    plain, _ = onnx_models
    src = tmp_path / "plain.onnx"
    src.write_bytes(plain.read_bytes())
    results = make_nncf_variants(
        src,
        ["int8_nncf", "int8_nncf_acc"],
        calibration_frames=frames(2, "train"),
        accuracy_frames=frames(1, "val"),
        eval_frames=frames(1, "test"),
        max_drop=0.01,
    )
    assert list(results) == ["int8_nncf+fp32", "int8_nncf_acc+fp32"]
    for r in results.values():
        assert Path(r["path"]).is_file() and Path(r["path"]).with_suffix(".bin").is_file()
        assert r["fake_quantize"] > 0 and r["nonfinite"] == 0
        assert math.isfinite(r["abs_rel"]) and r["abs_rel"] > 0 and 0 <= r["delta_1.25"] <= 1
        assert r["recommended"] == (r["abs_rel"] <= 0.01)
        # each variant's error record, which `auto` reads (int8_nncf first, then int8_nncf_acc)
        record = json.loads(Path(r["path"]).with_name(Path(r["path"]).stem + ".error.json").read_text())
        assert record["abs_rel"] == pytest.approx(r["abs_rel"])
        # where it was measured, and the overflow fix it was quantised with (auto reads both): every
        # int8 weight within +-64, so a CPU without int8 dot products cannot saturate its 16-bit sums
        assert record["measured_on"] == auto_measured_on() and record["overflow_fix"] == "enable"
        assert record["model_sha256"] == file_sha256(src)  # the fp32 file it was measured against
        assert int8_weight_peak(r["path"]) <= 64
        # and its speed against OpenVINO's float path on this CPU class (auto passes a slower one over)
        speed = record["speed"]
        assert speed == r["speed"] and speed["cpu_class"] == detect().class_label
        assert speed["float"] in ("openvino fp32", "openvino bf16")
        assert speed["int8_ms"] > 0 and speed["float_ms"] > 0
    table = format_nncf_table(results)
    assert "| int8_nncf | fp32 |" in table and "| int8_nncf_acc | fp32 |" in table
    # the IR keeps the metadata and runs through the loader on the OpenVINO backend
    ir = nncf_variant_path(src, "int8_nncf")
    model = open_model(ir, size=(H, W), backend=None, precision=None)
    assert isinstance(model, OpenVinoDepthModel) and model.meta.precision == "int8_nncf"
    assert "int8_nncf (float layers fp32)" in model.providers[0]
    assert model.meta.model_name == "depthnet_b0" and np.isfinite(model.predict(frames(1)[0])).all()
    with pytest.raises(ValueError, match="needs accuracy frames"):
        make_nncf_variants(src, ["int8_nncf_acc"], calibration_frames=frames(1, "train"))
    with pytest.raises(ValueError, match="unknown NNCF variants"):
        make_nncf_variants(src, ["int4"], calibration_frames=frames(1, "train"))


def test_nncf_int8_of_a_frame_model_runs_odd_frames_past_its_preprocessing(onnx_models, tmp_path):
    """A uint8 frame model's int8 IR: calibrated on frames of a size its graph does not take
    (resized as uint8 to the graph's, `graph_input`), then fed odd frames normalised and resized
    in float through its network part, as ONNX Runtime and PyTorch do."""
    pytest.importorskip("nncf")
    from depthnet.export.nncf_quant import quantize_nncf

    _, frame_model = onnx_models
    src = tmp_path / "frame.onnx"
    src.write_bytes(frame_model.read_bytes())
    info = quantize_nncf(src, tmp_path / "frame.int8_nncf.xml", frames(2, "train", 70, 100))
    assert info["fake_quantize"] > 0
    model = OpenVinoDepthModel(info["path"], "fp32", size=(70, 100), cache=False)
    odd = frames(1, "test", 70, 100)[0]
    x, size = model.prepare(odd)
    assert x.dtype == np.float32 and x.shape == (1, 3, 64, 96) and size == (64, 96)
    depth = model.predict(odd)
    assert depth.shape == (70, 100) and np.isfinite(depth).all()
    fp32 = OpenVinoDepthModel(src, "fp32", size=(70, 100), cache=False).predict(odd)
    assert depth_error(fp32, depth)["abs_rel"] < 0.05


def quantised_inputs(ir_path, names) -> dict[str, bool]:
    """For each named layer of an OpenVINO IR: whether its activation input comes from a FakeQuantize."""
    ops = {op.get_friendly_name(): op for op in shared_core().read_model(str(ir_path)).get_ordered_ops()}
    return {
        n: ops[n].input(0).get_source_output().get_node().get_type_name() == "FakeQuantize" for n in names
    }


def int8_weight_peak(ir_path) -> int:
    """The largest |int8 weight| of an OpenVINO IR (its compressed int8 constants)."""
    model = shared_core().read_model(str(ir_path))
    return max(
        int(np.abs(op.get_data().astype(np.int32)).max())
        for op in model.get_ops()
        if op.get_type_name() == "Constant" and op.get_output_element_type(0).get_type_name() == "i8"
    )


def test_nncf_int8_takes_full_range_weights_only_when_asked(onnx_models, tmp_path):
    """``overflow_fix="disable"``: int8 weights over the whole range (the default keeps them within
    +-64, checked on both variants in `test_nncf_int8_runs_and_reports_its_error`); an unknown
    value is refused."""
    pytest.importorskip("nncf")
    from depthnet.export.nncf_quant import nncf_options, quantize_nncf

    plain, _ = onnx_models
    full = quantize_nncf(plain, tmp_path / "full.xml", frames(2, "train"), overflow_fix="disable")
    assert full["overflow_fix"] == "disable" and int8_weight_peak(full["path"]) > 100
    with pytest.raises(ValueError, match="overflow_fix must be one of"):
        nncf_options(shared_core().read_model(str(plain)), 2, overflow_fix="half")


def test_nncf_int8_keeps_the_first_and_the_last_layer_floating_point(onnx_models, tmp_path):
    pytest.importorskip("nncf")
    from depthnet.export.nncf_quant import end_layers, quantize_nncf

    plain, _ = onnx_models
    ends = end_layers(shared_core().read_model(str(plain)))
    assert len(ends) == 2 and "patch_embed1" in ends[0] and "/decoder/head/" in ends[1], ends
    kept = quantize_nncf(plain, tmp_path / "kept.xml", frames(2, "train"))
    every = quantize_nncf(plain, tmp_path / "every.xml", frames(2, "train"), float_ends=False)
    assert quantised_inputs(kept["path"], ends) == dict.fromkeys(ends, False)
    assert quantised_inputs(every["path"], ends) == dict.fromkeys(ends, True)
    assert 0 < kept["fake_quantize"] < every["fake_quantize"]


def test_nncf_cli_refuses_bad_counts(capsys):
    pytest.importorskip("nncf")
    from depthnet.export.nncf_quant import main

    for bad in (["--eval-frames", "0"], ["--max-drop", "0"], ["--variants", "int4"]):
        with pytest.raises(SystemExit) as exc:
            main(["model.onnx", *bad])
        assert exc.value.code == 2
    assert "frame counts must be >= 1" in capsys.readouterr().err


def test_depthnet_quantize_names_a_bad_model_or_output_before_the_work(onnx_models, tmp_path, capsys):
    pytest.importorskip("nncf")
    from depthnet.cli import run

    plain, _ = onnx_models
    assert run("quantize", [str(tmp_path / "missing.onnx")]) == 2
    assert "missing.onnx: not an ONNX file" in capsys.readouterr().err
    weights = tmp_path / "best.pt"
    weights.write_bytes(b"not onnx")
    assert run("quantize", [str(weights)]) == 2
    assert "best.pt: not an ONNX file" in capsys.readouterr().err
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    model = tmp_path / "m.onnx"
    model.write_bytes(plain.read_bytes())
    assert run("quantize", [str(model), "--json", str(blocker / "report.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("depthnet quantize: error: --json") and "a_file" in err, err
    assert not list(tmp_path.glob("m.int8_nncf*")), "nothing is written when an output is refused"


def test_frames_from_images_are_disjoint_resized_and_skip_an_unreadable_file(tmp_path):
    import cv2

    from depthnet.export.variants import frames_from_images, image_files

    (tmp_path / "seq" / "b").mkdir(parents=True)
    for i in range(10):  # each file a flat grey of its own value: a frame says which file it came from
        folder = tmp_path / "seq" / ("b" if i % 2 else "")
        cv2.imwrite(str(folder / f"f{i:02d}.png"), np.full((30, 40, 3), 10 * i + 5, np.uint8))
    (tmp_path / "seq" / "f03_broken.jpg").write_bytes(b"not an image")
    (tmp_path / "seq" / "notes.txt").write_text("not an image file")
    assert len(image_files([tmp_path / "seq", str(tmp_path / "seq" / "b" / "*.png")])) == 11  # each once
    sets, skipped = frames_from_images([tmp_path / "seq"], (3, 2, 2), H, W, seed=0)
    assert [len(s) for s in sets] == [3, 2, 2]
    values = [int(f[0, 0, 0]) for s in sets for f in s]
    assert len(set(values)) == 7, "the three sets share no frame"
    assert all(f.shape == (H, W, 3) and f.dtype == np.uint8 for s in sets for f in s)
    assert len(skipped) == 1 and "f03_broken.jpg" in skipped[0]
    again, _ = frames_from_images([tmp_path / "seq"], (3, 2, 2), H, W, seed=0)
    assert [int(f[0, 0, 0]) for s in again for f in s] == values  # the seed fixes the deal
    with pytest.raises(ValueError, match="10 readable frames, 11 needed"):
        frames_from_images([tmp_path / "seq"], (9, 1, 1), H, W)
    with pytest.raises(ValueError, match="11 frames in the image and video files, 12 needed"):
        frames_from_images([tmp_path / "seq"], (10, 1, 1), H, W)
    with pytest.raises(FileNotFoundError, match="nope: no such file or folder"):
        image_files([tmp_path / "nope"])
    with pytest.raises(FileNotFoundError, match=r"\*.bmp: no file matches"):
        image_files([str(tmp_path / "seq" / "*.bmp")])


def test_frames_from_images_reads_the_frames_of_a_video(tmp_path):
    import cv2

    from depthnet.export.variants import frames_from_images

    video = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (40, 30))
    assert writer.isOpened()
    for i in range(12):  # a flight of 12 frames, each a flat grey of its own value
        writer.write(np.full((30, 40, 3), 20 * i + 10, np.uint8))
    writer.release()
    (tmp_path / "broken.mp4").write_bytes(b"not a video")
    sets, skipped = frames_from_images([video, tmp_path / "broken.mp4"], (2, 1, 1), H, W, seed=1)
    values = sorted(round((int(f[0, 0, 0]) - 10) / 20) for s in sets for f in s)
    assert values == [0, 4, 7, 11], "evenly spaced over the flight (MJPG: grey levels within a few counts)"
    assert all(f.shape == (H, W, 3) for s in sets for f in s)
    assert len(skipped) == 1 and "broken.mp4: cannot open as a video" in skipped[0]


def test_depthnet_quantize_calibrates_on_the_users_images(onnx_models, tmp_path, capsys, monkeypatch):
    """`--images` frames, on a CPU whose OpenVINO runs no bf16 (faked): the default measures the
    fp32 hint only, and an explicit bf16 is refused before the quantisation."""
    pytest.importorskip("nncf")
    import depthnet.export.nncf_quant as nncf_quant
    from depthnet.cli import run

    monkeypatch.setattr(nncf_quant, "bf16_supported", lambda: False)

    plain, _ = onnx_models
    model = tmp_path / "m.onnx"
    model.write_bytes(plain.read_bytes())
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run("quantize", [str(model), "--images", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "--images" in err and "empty: no image or video files" in err, err
    assert not list(tmp_path.glob("m.int8_nncf*")), "refused before the work"
    frames_dir = tmp_path / "camera"
    frames_dir.mkdir()
    import cv2

    for i, f in enumerate(sample_frames(3, 48, 72, split="test")):  # another size: resized to --size
        cv2.imwrite(str(frames_dir / f"frame_{i}.png"), f)
    argv = [str(model), "--images", str(frames_dir), "--variants", "int8_nncf", "--size", str(H), str(W)]
    argv += ["--calibration-frames", "2", "--accuracy-frames", "1", "--eval-frames", "1"]
    with pytest.raises(SystemExit) as refused:
        run("quantize", argv + ["--runtime-precisions", "fp32", "bf16"])
    assert refused.value.code == 2
    assert "--runtime-precisions bf16: OpenVINO runs no bf16 on this CPU" in capsys.readouterr().err
    assert not list(tmp_path.glob("m.int8_nncf*")), "refused before the work"
    assert run("quantize", argv + ["--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert list(json.loads((tmp_path / "r.json").read_text())) == ["int8_nncf+fp32"]
    assert "held-out frames of --images (0 unreadable files or frames skipped)" in out, out
    assert "accuracy control on 0" in out  # 3 images suffice: the plain variant takes no accuracy frames
    (result,) = json.loads((tmp_path / "r.json").read_text()).values()
    assert result["fake_quantize"] > 0 and math.isfinite(result["abs_rel"])
    record = json.loads((tmp_path / "m.int8_nncf.error.json").read_text())
    assert record["frames"] == 1 and record["abs_rel"] == pytest.approx(result["abs_rel"])
