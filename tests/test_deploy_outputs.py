"""Outputs checked before the work (ground station --out / --summary / --video, export output),
later write failures named, the export's cleanup never masking the original error, and the
depth video's lost frames reported once with their count and in the exit status."""

from __future__ import annotations

import hashlib
import importlib.util
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import depthnet.station.video as video_module
from depthnet.checkpoint import model_checkpoint, save_checkpoint
from depthnet.errors import OutputPathError
from depthnet.export.exporter import ExportError, export_onnx, run_export
from depthnet.files import check_output_path
from depthnet.models import build_model
from depthnet.runtime.onnx_runtime import OnnxDepthModel
from depthnet.station.runner import RunnerOptions, run
from depthnet.station.sources import Frame, FrameSource

ROOT = Path(__file__).resolve().parents[1]
H, W = 64, 96


def cli_main(argv: list[str]) -> int:
    spec = importlib.util.spec_from_file_location("ground_station_cli", ROOT / "export" / "ground_station.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(argv)


@pytest.fixture(scope="module")
def onnx_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("out") / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), path)
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "b0.pt", model_checkpoint(build_model("depthnet_b0"))
    )


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def synthetic(model: Path, *extra: str) -> list[str]:
    return ["--model", str(model), "--source", "synthetic", "--synthetic-size", "64x96", "--max-frames", "2",
            "--log-every", "0", *extra]  # fmt: skip


def test_check_output_path_changes_nothing(tmp_path):
    existing = tmp_path / "old.jsonl"
    existing.write_text("previous run\n")
    assert check_output_path(existing, "--out") == existing and existing.read_text() == "previous run\n"
    nested = tmp_path / "a" / "b" / "out.json"
    assert check_output_path(nested, "--summary") == nested and not (tmp_path / "a").exists()
    with pytest.raises(OutputPathError, match="--summary .*: is a directory"):
        check_output_path(tmp_path, "--summary")
    with pytest.raises(OutputPathError, match="old.jsonl is not a directory"):
        check_output_path(existing / "x.json", "--out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.jsonl"]  # no probe file left


@pytest.mark.parametrize(
    "option, bad",
    [
        ("--summary", lambda d: d),  # a directory
        ("--out", lambda d: d / "old.jsonl" / "x.jsonl"),  # under a file
        ("--video", lambda d: d / "depth.xyz"),  # a container OpenCV cannot write
        ("--video", lambda d: d / "old.jsonl" / "v.mp4"),
    ],
)
def test_unwritable_outputs_are_refused_before_the_model_loads(tmp_path, capsys, option, bad):
    """Exit 2 naming the option and the path, before the model is even opened (here it does not
    exist), and the previous run's files are untouched."""
    old = tmp_path / "old.jsonl"
    old.write_text('{"frame": 0}\n')
    before = sha(old)
    argv = synthetic(tmp_path / "missing.onnx", "--out", str(old), option, str(bad(tmp_path)))
    if option == "--out":
        argv = synthetic(tmp_path / "missing.onnx", option, str(bad(tmp_path)))
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert f"error: {option} {bad(tmp_path)}" in err and "not found" not in err
    assert sha(old) == before


def test_the_same_file_for_two_outputs_is_refused(onnx_model, tmp_path, capsys):
    path = tmp_path / "o.json"
    assert cli_main(synthetic(onnx_model, "--out", str(path), "--summary", str(path))) == 2
    assert "--out and --summary name the same file" in capsys.readouterr().err and not path.exists()


def test_write_failures_during_the_run_name_the_path(onnx_model, capsys):
    """/dev/full: every write fails with ENOSPC. --out stops the run (exit 1, naming the file);
    --summary is written after the run (exit 1, naming the file)."""
    assert cli_main(synthetic(onnx_model, "--out", "/dev/full")) == 1
    err = capsys.readouterr().err
    assert "error: /dev/full: writing the JSON line of frame 0 failed" in err
    assert cli_main(synthetic(onnx_model, "--out", "/dev/null", "--summary", "/dev/full")) == 1
    assert "error: --summary /dev/full: writing failed" in capsys.readouterr().err


class Frames(FrameSource):
    name, fps = "frames", 30.0

    def __init__(self, n: int) -> None:
        self.n = n

    def __iter__(self):
        rng = np.random.default_rng(0)
        for i in range(self.n):
            yield Frame(i, i / 30, rng.integers(0, 256, (H, W, 3), dtype=np.uint8))


class ClosedWriter:
    """A cv2.VideoWriter that never opens (codec missing at run time, disk gone ...)."""

    def __init__(self, *args):
        pass

    def isOpened(self):
        return False

    def write(self, image):
        raise AssertionError("never called on a writer that did not open")

    def release(self):
        pass


class NoFileWriter(ClosedWriter):
    """Opens and takes frames, but no file ever reaches the disk."""

    def isOpened(self):
        return True

    def write(self, image):
        pass


def test_a_video_writer_that_never_opens_is_reported_once(onnx_model, tmp_path, monkeypatch):
    monkeypatch.setattr(video_module.cv2, "VideoWriter", ClosedWriter)
    log = io.StringIO()
    summary = run(OnnxDepthModel(onnx_model), Frames(4), video=tmp_path / "v.mp4", log=log,
                  options=RunnerOptions(log_every=0))  # fmt: skip
    assert summary.frames_processed == 4 and summary.video_errors == 4
    assert "cannot open a video writer" in summary.video_error and "4 of 4 frames lost" in summary.text()
    assert log.getvalue().count("depth video") == 1


def test_a_video_file_missing_after_the_run_counts_every_frame(onnx_model, tmp_path, monkeypatch):
    monkeypatch.setattr(video_module.cv2, "VideoWriter", NoFileWriter)
    summary = run(OnnxDepthModel(onnx_model), Frames(3), video=tmp_path / "v.mp4", log=io.StringIO(),
                  options=RunnerOptions(log_every=0))  # fmt: skip
    assert summary.video_errors == 3 and "missing or empty" in summary.video_error


def test_a_failing_write_loses_only_its_frame(onnx_model, tmp_path, monkeypatch):
    real = cv2.VideoWriter
    calls = {"n": 0}

    class Flaky:
        def __init__(self, *args):
            self.writer = real(*args)

        def isOpened(self):
            return self.writer.isOpened()

        def write(self, image):
            calls["n"] += 1
            if calls["n"] == 2:
                raise cv2.error("simulated write failure")
            self.writer.write(image)

        def release(self):
            self.writer.release()

    monkeypatch.setattr(video_module.cv2, "VideoWriter", Flaky)
    path = tmp_path / "v.avi"
    log = io.StringIO()
    summary = run(
        OnnxDepthModel(onnx_model), Frames(3), video=path, log=log, options=RunnerOptions(log_every=0)
    )
    assert summary.video_errors == 1 and "simulated write failure" in summary.video_error
    assert int(cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    assert log.getvalue().count("depth video") == 1


def test_lost_video_frames_set_the_exit_status(onnx_model, tmp_path, monkeypatch, capsys):
    """The writer opens for the check before the first frame, then not: exit 1, the summary
    says how many frames are missing from the video."""
    real, made = cv2.VideoWriter, []

    def first_only(*args):
        made.append(args)
        return real(*args) if len(made) == 1 else ClosedWriter()

    monkeypatch.setattr(video_module.cv2, "VideoWriter", first_only)
    out, summary = tmp_path / "o.jsonl", tmp_path / "s.json"
    argv = synthetic(
        onnx_model, "--out", str(out), "--video", str(tmp_path / "v.avi"), "--summary", str(summary)
    )
    assert cli_main(argv) == 1
    assert "2 of 2 frames lost from the depth video" in capsys.readouterr().err
    assert json.loads(summary.read_text())["video_errors"] == 2 and len(out.read_text().splitlines()) == 2


def export_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("export", overrides=list(overrides))


def test_export_output_checked_before_the_checkpoint_loads(tmp_path):
    folder = tmp_path / "taken"
    folder.mkdir()
    for output, message in ((folder, "is a directory"), (tmp_path / "f" / "m.onnx", "f is not a directory")):
        (tmp_path / "f").write_text("a file")
        with pytest.raises(OutputPathError, match=f"output {output}: .*{message}"):
            run_export(
                export_cfg(f"ckpt_path={tmp_path / 'missing.pt'}", f"output={output}"), echo=lambda s: None
            )
    with pytest.raises(OutputPathError, match="report"):
        run_export(
            export_cfg(
                f"ckpt_path={tmp_path / 'missing.pt'}", f"output={tmp_path / 'm.onnx'}", f"report={folder}"
            ),
            echo=lambda s: None,
        )


def test_export_cleanup_never_masks_the_original_error(checkpoint, tmp_path, monkeypatch):
    import onnx

    import depthnet.export.exporter as export_module

    def broken_check(path):
        raise onnx.checker.ValidationError("simulated checker failure")

    real_unlink = Path.unlink

    def stuck_unlink(self, *args, **kwargs):
        if self.name.endswith(".tmp"):
            raise PermissionError(13, "Permission denied", str(self))
        return real_unlink(self, *args, **kwargs)

    monkeypatch.setattr(export_module, "check_onnx", broken_check)
    monkeypatch.setattr(Path, "unlink", stuck_unlink)
    out = tmp_path / "m.onnx"
    with pytest.raises(ExportError, match="simulated checker failure") as err:
        run_export(export_cfg(f"ckpt_path={checkpoint}", f"output={out}"), echo=lambda s: None)
    assert "could not be removed" in str(err.value) and not out.exists()
