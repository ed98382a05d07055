"""bench/cpu_class.py runs every step of a CPU class's row, each as its own process, at the
``--smoke`` size (structure only: no timing is asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_utils import load_bench

pytest.importorskip("torch")
pytest.importorskip("openvino")
pytest.importorskip("nncf")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from depthnet.checkpoint import model_checkpoint, save_checkpoint
    from depthnet.export.exporter import export_onnx
    from depthnet.models import build_model

    d = tmp_path_factory.mktemp("cpu_class")
    net = build_model("depthnet_b0", decoder_channels=16).eval()
    save_checkpoint(d / "best.pt", model_checkpoint(net))
    export_onnx(net, d / "model.onnx")
    return d / "best.pt", d / "model.onnx"


def test_cpu_class_smoke_runs_every_step(trained, tmp_path, capsys):
    ckpt, onnx = trained
    out = tmp_path / "report"
    assert (
        load_bench("cpu_class").main(["--ckpt", str(ckpt), "--onnx", str(onnx), "--out", str(out), "--smoke"])
        == 0
    )
    result = json.loads((out / "summary.json").read_text())
    assert [s["step"] for s in result["steps"]] == list(load_bench("cpu_class").STEPS)
    assert all(s["rc"] == 0 and s["wall_s"] > 0 for s in result["steps"]), result["steps"]
    info = json.loads((out / "info.json").read_text())  # depthnet info's record, stdout alone
    assert info["cpu"]["class_label"] == result["cpu"]["class_label"], info
    for name in ("quantize", "int8_variants", "quick", "loop_model", "loop_random"):
        assert json.loads((out / f"{name}.json").read_text()), name
    loop = json.loads((out / "loop_model.json").read_text())
    assert {r["precision"] for r in loop["rows"]} >= {"fp32"} and loop["rows"][0]["choice"]
    assert (onnx.parent / "model.int8_nncf.xml").is_file()  # the quantize step wrote the variant beside it
    summary = (out / "summary.md").read_text()
    assert "| quick | 0 |" in summary and "CPU:" in summary


def test_cpu_class_refuses_bad_input_before_the_work(trained, tmp_path, capsys):
    ckpt, onnx = trained
    bench = load_bench("cpu_class")
    for argv, message in (
        (["--ckpt", str(tmp_path / "none.pt"), "--onnx", str(onnx)], "--ckpt: "),
        (["--ckpt", str(ckpt), "--onnx", str(ckpt)], "--onnx: "),
        (["--ckpt", str(ckpt), "--onnx", str(onnx), "--skip", "floors"], "--skip: unknown steps ['floors']"),
    ):
        with pytest.raises(SystemExit) as exc:
            bench.main([*argv, "--out", str(tmp_path / "r")])
        assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "r").exists(), "nothing is made before the input is checked"
