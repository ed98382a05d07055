"""One logging set-up (`depthnet.logs`): the console and the log file hold the same lines, log
lines never share a line with a progress bar, and the export and the ground station write their
logs (evaluation: tests/test_evaluation.py, calibration: tests/test_plots.py). Also the named
output dimensions of the exported frame model."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import onnx
import onnxruntime as ort
import pytest
import torch
from hydra import compose, initialize_config_dir
from tqdm import tqdm

from depthnet.checkpoint import model_checkpoint, save_checkpoint
from depthnet.export.exporter import run_export
from depthnet.logs import FILE_ONLY, LogWriter, logging_to
from depthnet.models import build_model
from depthnet.station import cli

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("depthnet.tests")


def _messages(log_file: Path) -> list[str]:
    """The messages of a log file (time stamp and level stripped)."""
    return [line.split("] ", 1)[1] for line in log_file.read_text().splitlines() if line[:1].isdigit()]


def test_console_and_file_hold_the_same_lines(tmp_path, capsys):
    with logging_to(tmp_path / "sub" / "run.log"):
        log.info("first %d", 1)
        log.warning("careful")
        log.error("only in the file", extra=FILE_ONLY)
        logging.getLogger("elsewhere").warning("not ours")  # other libraries are left alone
    out, err = capsys.readouterr()
    assert out == "first 1\n" and err == "warning: careful\n"
    text = (tmp_path / "sub" / "run.log").read_text()
    assert "[INFO] first 1" in text and "[WARNING] careful" in text and "[ERROR] only in the file" in text
    assert "not ours" not in text
    logger = logging.getLogger("depthnet")
    assert not any(isinstance(h, logging.FileHandler) for h in logger.handlers)  # closed and removed


def test_one_stream_nested_files_and_restored_logger(tmp_path, capsys):
    logger = logging.getLogger("depthnet")
    before = (list(logger.handlers), logger.level, logger.propagate)
    with logging_to(tmp_path / "outer.log", stream=sys.stderr):
        log.info("outer")
        with logging_to(tmp_path / "inner.log"):
            log.info("both")
    out, err = capsys.readouterr()
    assert out == "" and err == "outer\nboth\n"  # one console handler: no line twice
    assert _messages(tmp_path / "outer.log") == ["outer", "both"]
    assert _messages(tmp_path / "inner.log") == ["both"]
    assert (list(logger.handlers), logger.level, logger.propagate) == before


def test_log_lines_do_not_share_a_line_with_the_progress_bar(capsys):
    with logging_to(stream=sys.stderr):
        for i in tqdm(range(4), desc="loop", file=sys.stderr, mininterval=0, miniters=1):
            if i == 2:
                log.info("halfway there")
    err = capsys.readouterr().err
    segments = [s for s in err.replace("\n", "\r").split("\r") if "halfway there" in s]
    assert segments == ["halfway there"]  # the bar was cleared first, and drawn again after
    assert "loop" in err.split("halfway there")[1]


def test_log_writer_turns_printed_lines_into_records(tmp_path, capsys):
    with logging_to(tmp_path / "w.log", stream=sys.stderr):
        writer = LogWriter(log)
        print("[ground-station] frame 1: hello", file=writer)
        writer.write("partial ")
        writer.write("line\nnext")
        writer.flush()
    assert capsys.readouterr().err == "[ground-station] frame 1: hello\npartial line\nnext\n"
    assert _messages(tmp_path / "w.log") == ["[ground-station] frame 1: hello", "partial line", "next"]


# ----------------------------------------------------------------------------- export and ground station
def _export_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("export", overrides=list(overrides))


@pytest.fixture(scope="module")
def b0_ckpt(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "b0.pt", model_checkpoint(build_model("depthnet_b0").eval())
    )


@pytest.fixture(scope="module")
def frame_model(b0_ckpt, tmp_path_factory):
    """A B0 frame model (uint8 HxWx3 input, in-graph resizing) exported through the real config."""
    out = tmp_path_factory.mktemp("logs") / "models" / "b0_frame.onnx"
    cfg = _export_cfg(
        f"ckpt_path={b0_ckpt}",
        f"output={out}",
        "embed_preprocessing=true",
        "resize_to_multiple=true",
        f"parity.sizes={json.dumps([[64, 96]])}",
    )
    return out, run_export(cfg)


def test_export_log_next_to_the_model(frame_model, capsys):
    out, report = frame_model
    log_file = out.with_suffix(".log")
    assert log_file.is_file() and out.with_name("b0_frame.log") == log_file
    messages = _messages(log_file)
    assert any(m.startswith("exported depthnet_b0") for m in messages)
    assert any(m.startswith("parity 64x96") for m in messages) and messages[-1] == f"wrote {out}"
    assert report.parity_ok


def test_failed_parity_keeps_its_log_next_to_the_kept_model(b0_ckpt, tmp_path, capsys):
    from depthnet.errors import ParityError

    out = tmp_path / "m.onnx"
    cfg = _export_cfg(
        f"ckpt_path={b0_ckpt}", f"output={out}", "parity.sizes=[[64,64]]", "parity.atol=-1", "check=false"
    )
    with pytest.raises(ParityError):
        run_export(cfg)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.parity_failed.log", "m.parity_failed.onnx"]
    messages = _messages(tmp_path / "m.parity_failed.log")
    assert any("FAILED" in m for m in messages) and "parity check failed" in messages[-1]
    assert "parity check failed" not in capsys.readouterr().err  # the CLI prints that line itself


def test_frame_model_output_dims_are_named(frame_model):
    out, _ = frame_model
    dims = [
        d.dim_param or d.dim_value for d in onnx.load(str(out)).graph.output[0].type.tensor_type.shape.dim
    ]
    assert dims == ["batch", 1, "height", "width"]
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert sess.get_outputs()[0].shape == ["batch", 1, "height", "width"]
    assert sess.get_inputs()[0].shape == ["height", "width", 3]


def _station(model: Path, *extra: str) -> int:
    return cli.main(
        ["--model", str(model), "--source", "synthetic", "--synthetic-size", "64x96", "--max-frames", "3"]
        + ["--log-every", "1", *extra]
    )


def test_ground_station_log_next_to_out_or_at_log(frame_model, tmp_path, capsys):
    model, _ = frame_model
    out = tmp_path / "run" / "frames.jsonl"
    assert _station(model, "--out", str(out), "--video", str(tmp_path / "run" / "depth.mp4")) == 0
    console = capsys.readouterr().err
    lines = [line for line in console.splitlines() if line.strip()]
    # the runtime choice, then the model line, then the run
    assert lines[0].startswith("[ground-station] backend=") and lines[1].startswith(
        "[ground-station] depthnet_b0"
    )
    assert any("FPS" in line for line in lines)
    text = (tmp_path / "run" / "frames.log").read_text()
    for line in lines:
        assert line.removeprefix("warning: ") in text  # the file holds what the console showed
    video = [p.name for p in (tmp_path / "run").glob("depth*.mp4")]
    assert video == ["depth.mp4"] or (video == ["depth.mp4v.mp4"] and "no H.264 encoder" in text)

    assert _station(model, "--log", str(tmp_path / "gs.log")) == 0  # JSON lines on stdout
    captured = capsys.readouterr()
    assert len(captured.out.strip().splitlines()) == 3 and "FPS" not in captured.out
    assert "FPS" in (tmp_path / "gs.log").read_text()

    assert _station(tmp_path / "missing.onnx", "--log", str(tmp_path / "bad.log")) == 2
    # a run refused before its first frame leaves no log behind: the error is on the console
    err = capsys.readouterr().err
    assert "error:" in err and "missing.onnx" in err and not (tmp_path / "bad.log").exists()
