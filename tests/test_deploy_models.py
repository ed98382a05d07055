"""Models the deployment side refuses or accepts: a checkpoint with non-finite weights (export and
ground station), an ONNX file passed where a checkpoint is expected, a model whose output is
never finite, and ``precisions=fp16`` given as one value."""

from __future__ import annotations

import importlib.util
import io
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from depthnet.checkpoint import is_onnx_file, load_checkpoint, model_checkpoint, save_checkpoint
from depthnet.errors import ModelInputError
from depthnet.export.exporter import export_onnx, run_export
from depthnet.export.variants import check_precisions
from depthnet.models import build_model
from depthnet.runtime.contract import read_metadata
from depthnet.runtime.torch_runtime import TorchDepthModel
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import Frame, FrameSource

ROOT = Path(__file__).resolve().parents[1]


def cli_main(argv: list[str]) -> int:
    spec = importlib.util.spec_from_file_location("ground_station_cli", ROOT / "export" / "ground_station.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(argv)


def export_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("export", overrides=list(overrides))


@pytest.fixture(scope="module")
def nets(tmp_path_factory):
    """A B0 checkpoint, the same with NaN in one weight tensor, and its ONNX export."""
    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("models")
    net = build_model("depthnet_b0").eval()
    good = save_checkpoint(d / "good.pt", model_checkpoint(net))
    state = model_checkpoint(net)
    name = next(k for k, v in state["model"].items() if v.is_floating_point() and v.numel() > 10)
    state["model"] = dict(state["model"])
    state["model"][name] = state["model"][name].clone()
    state["model"][name][0] = float("nan")
    diverged = save_checkpoint(d / "diverged.pt", state)
    onnx_path = d / "good.onnx"
    export_onnx(net, onnx_path)
    return good, diverged, onnx_path, name


def test_non_finite_weights_are_refused_by_the_ground_station(nets, capsys):
    _, diverged, _, name = nets
    with pytest.raises(ValueError, match=f"NaN or inf values .*{name}"):
        TorchDepthModel(diverged)
    argv = [
        "--model",
        str(diverged),
        "--source",
        "synthetic",
        "--synthetic-size",
        "64x96",
        "--max-frames",
        "1",
    ]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert f"error: {diverged}: 1 of " in err and "diverged" in err


def test_non_finite_weights_are_refused_by_the_export(nets, tmp_path):
    _, diverged, _, _ = nets
    out = tmp_path / "m.onnx"
    with pytest.raises(ValueError, match="NaN or inf"):
        run_export(export_cfg(f"ckpt_path={diverged}", f"output={out}"), echo=lambda s: None)
    assert list(tmp_path.iterdir()) == []


def test_an_onnx_file_where_a_checkpoint_is_expected_says_so(nets, tmp_path):
    _, _, onnx_path, _ = nets
    renamed = tmp_path / "model.pt"
    renamed.write_bytes(onnx_path.read_bytes())
    assert is_onnx_file(onnx_path) and is_onnx_file(renamed) and not is_onnx_file(nets[0])
    for path in (onnx_path, renamed):
        with pytest.raises(ValueError, match="is an ONNX model, not a depthnet checkpoint") as err:
            load_checkpoint(path)
        assert "weights_only" not in str(err.value)
    with pytest.raises(ValueError, match="is an ONNX model"):
        run_export(export_cfg(f"ckpt_path={onnx_path}", f"output={tmp_path / 'm.onnx'}"), echo=lambda s: None)
    with pytest.raises(ValueError, match="is an ONNX model"):
        TorchDepthModel(renamed)


class NanModel:
    """What an ONNX model exported from diverged weights does: NaN everywhere."""

    def __init__(self):
        self.meta = SimpleNamespace(correction=None, model_name="nan", precision="fp32", max_depth=10.0)
        self.path, self.providers = Path("nan.onnx"), ["stub"]

    def predict(self, frame):
        return np.full(frame.shape[:2], np.nan, np.float32)


class Frames(FrameSource):
    name = "frames"

    def __iter__(self):
        for i in range(5):
            yield Frame(i, i / 30, np.zeros((64, 96, 3), np.uint8))


def test_a_model_that_never_outputs_a_finite_depth_is_a_configuration_error():
    with pytest.raises(ModelInputError, match="first 3 frames: the depth map holds no finite value"):
        run(NanModel(), Frames(), log=io.StringIO(), options=RunnerOptions(log_every=0))


def test_precisions_as_a_single_value(nets, tmp_path):
    assert check_precisions("fp16") == ["fp16"]
    assert check_precisions("fp16,int8_dynamic") == ["fp16", "int8_dynamic"]
    assert check_precisions(["fp16", "fp16", "fp32"]) == ["fp16"] and check_precisions(None) == []
    good = nets[0]
    out = tmp_path / "m.onnx"
    cfg = export_cfg(
        f"ckpt_path={good}",
        f"output={out}",
        "precisions=fp16",
        "parity.enabled=false",
        "check=false",
        "quantization.eval_frames=0",
    )
    assert cfg.precisions == "fp16"  # what hydra makes of the command line
    report = run_export(cfg, echo=lambda s: None)
    assert list(report.precisions) == ["fp16"] and read_metadata(tmp_path / "m.fp16.onnx").precision == "fp16"
