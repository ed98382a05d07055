"""bench/loop.py runs end to end at a tiny size (structure only; timings are never asserted, rates
only as far as they must hold on any machine)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from bench_utils import load_bench

pytest.importorskip("torch")
pytest.importorskip("onnx")

ROOT = Path(__file__).resolve().parents[1]


def test_loop_bench_times_every_stage(tmp_path):
    out, md = tmp_path / "loop.json", tmp_path / "loop.md"
    argv = ["--models", "depthnet_b0", "--size", "64", "96", "--detector-side", "64", "--backend", "onnx"]
    argv += ["--runs", "1", "--warmup", "0", "--threads", "1", "--json", str(out), "--out-md", str(md)]
    argv += ["--seconds", "0"]
    assert load_bench("loop").main(argv) == 0
    result = json.loads(out.read_text())
    (row,) = result["rows"]
    assert row["model"] == "depthnet_b0" and result["size"] == [64, 96]
    assert set(row["median_ms"]) == {"detector", "depth", "readout", "obstacles", "control", "loop"}
    assert all(math.isfinite(v) and v > 0 for v in row["median_ms"].values())
    assert row["loop_hz"] == pytest.approx(1e3 / row["median_ms"]["loop"])
    assert row["loop_over_depth"] == pytest.approx(row["median_ms"]["loop"] / row["median_ms"]["depth"])
    assert result["detector_gflops"] > 0 and "| depthnet_b0 (onnx fp32) |" in md.read_text()
    assert row["rates"] == [] and "cpu_features" in result and "load average" in result["machine"]


def test_loop_bench_reports_the_rates_of_both_depth_modes(tmp_path):
    out, md = tmp_path / "loop.json", tmp_path / "loop.md"
    argv = ["--models", "depthnet_b0", "--size", "64", "96", "--detector-side", "64", "--backend", "onnx"]
    argv += ["--runs", "1", "--warmup", "0", "--threads", "1", "--json", str(out), "--out-md", str(md)]
    argv += ["--seconds", "1", "--fps", "10", "--setpoint-hz", "10"]
    assert load_bench("loop").main(argv) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert [r["mode"] for r in row["rates"]] == ["every", "newest"]
    for r in row["rates"]:
        assert all(r[k] > 0 for k in ("detector_hz", "depth_hz", "control_hz", "setpoint_hz")), r
        assert r["frames"] == 10 and r["control_modes"]["TRACK"] > 0  # the pedestrian's box is followed
    every, newest = row["rates"]
    assert every["depth_skipped"] is None and newest["depth_skipped"] >= 0
    assert every["depth_hz"] == every["control_hz"]  # the sequential loop: one depth map a control step
    assert "| depthnet_b0 (onnx fp32) | newest |" in md.read_text()


def test_stand_in_detector_has_the_v8_layout_and_yolov8n_flops():
    torch = pytest.importorskip("torch")
    from depthnet.models import count_flops

    net = load_bench("loop").StandInYolo().eval()
    x = torch.zeros(1, 3, 640, 640)
    assert tuple(net(x).shape) == (1, 84, 8400)
    assert count_flops(net, x) / 1e9 == pytest.approx(8.7, rel=0.05)  # ultralytics: YOLOv8n 8.7 GFLOPs


def test_loop_bench_runs_depth_and_detector_on_openvino(tmp_path):
    pytest.importorskip("openvino")
    out = tmp_path / "loop.json"
    argv = ["--models", "depthnet_b0", "--size", "64", "96", "--detector-side", "64", "--backend", "openvino"]
    argv += ["--runs", "1", "--warmup", "0", "--threads", "1", "--json", str(out), "--precision", "fp32"]
    argv += ["--seconds", "0"]
    assert load_bench("loop").main(argv) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["backend"] == "openvino" and row["precision"] == "fp32"
    assert row["providers"][0].startswith("OpenVINO") and all(v > 0 for v in row["median_ms"].values())


def test_loop_bench_runs_a_model_file_as_the_ground_station_opens_it(tmp_path):
    """``--model FILE``: the user's exported model, backend and precision chosen by ``auto`` on this
    CPU (the same resolution the ground station makes), the choice named in the row."""
    from depthnet.export.exporter import export_onnx
    from depthnet.models import build_model
    from depthnet.runtime.auto import resolve

    onnx_path = tmp_path / "model.onnx"
    export_onnx(build_model("depthnet_b0", decoder_channels=16).eval(), onnx_path, embed_preprocessing=True)
    out, md = tmp_path / "loop.json", tmp_path / "loop.md"
    argv = ["--model", str(onnx_path), "--size", "64", "96", "--detector-side", "64", "--runs", "1"]
    argv += ["--warmup", "0", "--threads", "1", "--json", str(out), "--out-md", str(md), "--seconds", "0"]
    assert load_bench("loop").main(argv + ["--precision", "auto", "fp32"]) == 0
    rows = json.loads(out.read_text())["rows"]
    expected, fp32 = resolve(onnx_path), resolve(onnx_path, precision="fp32")
    auto_row = rows[0]
    assert (auto_row["backend"], auto_row["precision"]) == (expected.backend, expected.precision)
    assert auto_row["choice"] == expected.line() and all(v > 0 for v in auto_row["median_ms"].values())
    assert f"| model.onnx ({expected.backend} {expected.precision}) |" in md.read_text()
    assert "backend and precision auto" in md.read_text()
    # fp32 beside it, unless auto chose fp32 on this CPU: then it is not timed twice
    if (fp32.backend, fp32.precision) == (expected.backend, expected.precision):
        assert len(rows) == 1
    else:
        (fp32_row,) = rows[1:]
        assert fp32_row["precision"] == "fp32" and fp32_row["choice"] == fp32.line()


def test_loop_bench_names_a_missing_model_file(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        load_bench("loop").main(["--model", str(tmp_path / "nope.onnx"), "--seconds", "0"])
    assert exc.value.code == 2 and "nope.onnx: no such file or folder" in capsys.readouterr().err
