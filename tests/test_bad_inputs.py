"""The bad-input table (docs/bad_inputs.md): every case runs the real command line
(``python -m depthnet SUB ...`` or a bench script, in a subprocess) on one bad input and checks
three things: the exit status, that the message names the file or key at fault, and that nothing
written before the command changed (SHA-256 of every file given as "kept").

Classes: corrupt, truncated or foreign files; wrong encodings; impossible options; unwritable
outputs; run folders of earlier trainings; signals. Inputs are tiny (depthnet_b0, 64x96 frames, one
training step). A case marked ``xfail(strict=True)`` is behaviour another change fixes: it flips
to a pass (and the strict mark to a failure) when that change lands.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from depthnet.checkpoint import model_checkpoint, save_checkpoint
from depthnet.data import fixtures as fx
from depthnet.export.exporter import export_onnx
from depthnet.models import build_model

ROOT = Path(__file__).resolve().parents[1]
H, W = 64, 96

#: one training step of depthnet_b0 on 4 synthetic 64x96 frames, no validation, no logger
TRAIN = [
    "experiment=quickstart",
    f"data.height={H}",
    f"data.width={W}",
    "data.num_train=4",
    "data.num_val=2",
    "trainer.batch_size=2",
    "trainer.max_steps=1",
    "trainer.val_every_steps=null",
    "trainer.val_at_end=false",
    "trainer.progress_bar=false",
    "logger=none",
]
#: evaluation on 2 synthetic frames without figures
EVAL_SYNTH = [
    "data=synthetic",
    f"data.height={H}",
    f"data.width={W}",
    "data.num_test=2",
    "eval.figures=false",
]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def command(args: list[str]) -> list[str]:
    """A bench script (``bench/x.py ...``) or a ``depthnet`` subcommand."""
    if args[0].endswith(".py"):
        return [sys.executable, str(ROOT / args[0]), *args[1:]]
    return [sys.executable, "-m", "depthnet", *args]


#: lines that show code or repeat the command line: a key named only there is not named
NOT_A_MESSAGE = ("Traceback", "Error executing job with overrides")


def message(proc: subprocess.CompletedProcess) -> str:
    """What the user reads, without traceback frames (indented lines) and hydra's echo of the
    overrides (`NOT_A_MESSAGE`)."""
    lines = (proc.stderr + "\n" + proc.stdout).splitlines()
    return "\n".join(
        line for line in lines if line and not line[0].isspace() and not line.startswith(NOT_A_MESSAGE)
    )


def snapshot(paths: list[Path]) -> dict[str, str]:
    """SHA-256 of every file under `paths` (folders recursively, hidden files included)."""
    out = {}
    for p in paths:
        files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


# ----------------------------------------------------------------------------- the inputs


@dataclass
class Inputs:
    """Files of every case, written once per module (`inputs`)."""

    dir: Path
    ckpt: Path = field(init=False)
    onnx: Path = field(init=False)

    def __post_init__(self) -> None:
        d = self.dir
        torch.manual_seed(0)
        net = build_model("depthnet_b0").eval()
        self.ckpt = save_checkpoint(d / "b0.pt", model_checkpoint(net))
        self.onnx = d / "b0.onnx"
        export_onnx(net, self.onnx)
        state = model_checkpoint(net)
        first = next(k for k, v in state["model"].items() if v.is_floating_point())
        state["model"][first] = torch.full_like(state["model"][first], float("nan"))
        save_checkpoint(d / "nan.pt", state)
        (d / "truncated.pt").write_bytes(self.ckpt.read_bytes()[:4096])
        (d / "truncated.onnx").write_bytes(self.onnx.read_bytes()[: self.onnx.stat().st_size // 2])
        # folder datasets: 16-bit millimetres (good), 8-bit 0..255 = 0..10 m, a truncated PNG
        pairs = fx.frames(2, H, W)
        for name, encode in (
            ("folder", lambda d_: np.rint(d_ * 1000).astype(np.uint16)),
            ("folder_u8", lambda d_: np.clip(np.rint(d_ / 10 * 255), 0, 255).astype(np.uint8)),
            ("folder_trunc", lambda d_: np.rint(d_ * 1000).astype(np.uint16)),
        ):
            root = d / name
            (root / "rgb").mkdir(parents=True)
            (root / "depth").mkdir()
            for i, (rgb, depth) in enumerate(pairs):
                cv2.imwrite(str(root / "rgb" / f"f{i}.png"), rgb[:, :, ::-1])
                cv2.imwrite(str(root / "depth" / f"f{i}.png"), encode(depth))
            (root / "test.txt").write_text("rgb/f0.png depth/f0.png\nrgb/f1.png depth/f1.png\n")
        png = d / "folder_trunc" / "depth" / "f1.png"
        png.write_bytes(png.read_bytes()[:100])
        lists = {
            "negative_focal.txt": "rgb/f0.png depth/f0.png 518.8579\nrgb/f1.png depth/f1.png -518.8579\n",
            "extra_columns.txt": "rgb/f0.png depth/f0.png 518.8579 0.5\n",
        }
        for name, text in lists.items():
            (d / "folder" / name).write_text(text)
        (d / "folder" / "utf16.txt").write_bytes("rgb/f0.png depth/f0.png\n".encode("utf-16"))
        # NYU labeled .mat + splits.mat (6 frames)
        fx.write_labeled_mat(d / "labeled.mat", n=6)
        fx.write_splits_mat(d / "splits.mat", [1, 2, 4, 5], [3, 6])
        # calibration pairs
        (d / "huge.csv").write_text("predicted,measured\n1e200,1e250\n1e300,1e200\n5e250,1e300\n")
        (d / "negative.csv").write_text("predicted,measured\n1.0,2.0\n2.0,-3.0\n3.0,4.0\n")
        (d / "good.csv").write_text("predicted,measured\n1.0,1.2\n2.0,2.1\n3.0,3.3\n")
        (d / "utf16.csv").write_bytes("predicted,measured\n1,2\n2,3\n3,4\n".encode("utf-16"))
        (d / "calib.yaml").write_text("c_o: 0.1\nc_s: 1.0\n")  # an earlier result: must survive
        (d / "a_file").write_text("not a folder\n")  # outputs "inside" it cannot be written
        (d / "boxes_unknown_key.jsonl").write_text(
            '{"frame": 0, "detections": [{"x1": 10, "y1": 10, "x2": 40, "y2": 50}]}\n'
        )
        box = '{"frame": 0, "boxes": [{"x1": 10, "y1": 10, "x2": 40, "y2": 50, "label": "person", "score": %s}]}\n'
        (d / "boxes_score_neg.jsonl").write_text(box % "0.5" + box.replace('"frame": 0', '"frame": 1') % "-3")
        (d / "boxes_score_7.jsonl").write_text(box % "7")
        (d / "boxes_empty.jsonl").write_text("")
        (d / "garbage.onnx").write_bytes(b"not an onnx model\n" * 8)  # a --detector that is no model
        (d / "text.pt").write_text("not a checkpoint\n")
        (d / "empty.pt").write_bytes(b"")
        (d / "imgs").mkdir()
        cv2.imwrite(str(d / "imgs" / "a.png"), pairs[0][0][:, :, ::-1])
        cv2.imwrite(str(d / "tiny.png"), pairs[0][0][:1, :1])
        (d / "results_bad.json").write_text("{not json")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Inputs:
    return Inputs(tmp_path_factory.mktemp("bad_inputs"))


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """A finished one-step training run folder (checkpoints/last.pt, .hydra/, train.log)."""
    run = tmp_path_factory.mktemp("trained") / "run"
    proc = subprocess.run(
        command(["train", *TRAIN, f"hydra.run.dir={run}"]),
        cwd=run.parent,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (run / "checkpoints" / "last.pt").is_file() and (run / ".hydra" / "config.yaml").is_file()
    return run


# ----------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Case:
    """``args(i, out)`` -> the command line (`i`: `Inputs`, `out`: an empty folder for outputs);
    the exit status; strings the message must contain (``{in}``, ``{out}`` and ``{run}`` are
    replaced by the folders); files / folders that must keep their bytes; outputs that must not
    appear; the change a case waits for (``xfail``)."""

    kind: str
    id: str
    args: Callable[[Inputs, Path], list[str]]
    rc: int | tuple[int, ...]
    names: tuple[str, ...]
    kept: tuple[str, ...] = ()
    absent: tuple[str, ...] = ()
    xfail: str | None = None
    run_dir: bool = False


def _gs(i: Inputs, *extra: str, model: Path | None = None) -> list[str]:
    return ["ground-station", "--model", str(model or i.onnx), "--source", "synthetic",
            "--synthetic-size", f"{H}x{W}", "--max-frames", "2", *extra]  # fmt: skip


def _predict(i: Inputs, out: Path, *extra: str, inputs: str = "imgs") -> list[str]:
    return [
        "predict",
        "--model",
        str(i.onnx),
        "--input",
        str(i.dir / inputs),
        "--out",
        str(out),
        "--quiet",
        *extra,
    ]


def _sim(out: Path, *extra: str) -> list[str]:
    return ["simulate", "figures=false", "sim.duration_s=0.5", f"hydra.run.dir={out}", *extra]


def _eval_folder(i: Inputs, out: Path, root: str, *extra: str) -> list[str]:
    return ["evaluate", f"ckpt_path={i.ckpt}", "data=folder", f"data.root={i.dir / root}",
            "data.test_list=test.txt", "eval.figures=false", f"hydra.run.dir={out}", *extra]  # fmt: skip


# fmt: off
CASES = [
    # -- corrupt, truncated or foreign files
    Case("corrupt", "evaluate-truncated-checkpoint",
         lambda i, o: ["evaluate", f"ckpt_path={i.dir / 'truncated.pt'}", *EVAL_SYNTH, f"hydra.run.dir={o}"],
         2, ("{in}/truncated.pt", "truncated"), ("{in}/truncated.pt",), ("{out}/results.json", "{out}")),
    Case("corrupt", "export-onnx-given-as-checkpoint",
         lambda i, o: ["export", f"ckpt_path={i.onnx}", f"output={o / 'm.onnx'}"],
         2, ("{in}/b0.onnx", "ONNX"), ("{in}/b0.onnx",), ("{out}/m.onnx",)),
    Case("corrupt", "ground-station-truncated-onnx",
         lambda i, o: _gs(i, "--out", str(o / "d.jsonl"), model=i.dir / "truncated.onnx"),
         2, ("{in}/truncated.onnx",), ("{in}/truncated.onnx",)),
    Case("corrupt", "ground-station-non-finite-weights",
         lambda i, o: _gs(i, "--out", str(o / "d.jsonl"), model=i.dir / "nan.pt"),
         2, ("{in}/nan.pt", "NaN or inf"), ("{in}/nan.pt",)),
    Case("corrupt", "ground-station-boxes-unknown-key",
         lambda i, o: _gs(i, "--boxes", str(i.dir / "boxes_unknown_key.jsonl"), "--out", str(o / "d.jsonl")),
         2, ("{in}/boxes_unknown_key.jsonl:1",), ("{in}/boxes_unknown_key.jsonl",)),
    Case("corrupt", "calibrate-binary-pairs",
         lambda i, o: ["calibrate", "fit", "--pairs", str(i.dir / "b0.onnx"), "--out", str(o / "c.yaml")],
         2, ("{in}/b0.onnx",), ("{in}/b0.onnx",), ("{out}/c.yaml",)),
    Case("corrupt", "prepare-nyu-splits-given-as-labeled",
         lambda i, o: ["prepare-nyu", "--labeled", str(i.dir / "splits.mat"), "--splits",
                       str(i.dir / "splits.mat"), "--out", str(o / "nyu"), "--quiet"],
         2, ("{in}/splits.mat", "MATLAB v5"), ("{in}/splits.mat",)),
    Case("corrupt", "evaluate-truncated-depth-png",
         lambda i, o: _eval_folder(i, o, "folder_trunc"),
         2, ("{in}/folder_trunc/depth/f1.png", "test.txt line 2"), ("{in}/folder_trunc",), ("{out}/results.json",)),
    # -- wrong encodings
    Case("encoding", "evaluate-8bit-depth-with-mm-scale",
         lambda i, o: _eval_folder(i, o, "folder_u8"),
         2, ("{in}/folder_u8/depth/f0.png", "data.depth_scale=0.001"), ("{in}/folder_u8",), ("{out}/results.json",)),
    Case("encoding", "evaluate-utf16-list",
         lambda i, o: _eval_folder(i, o, "folder", "data.test_list=utf16.txt"),
         2, ("{in}/folder/utf16.txt", "UTF-8"), ("{in}/folder",), ("{out}/results.json",)),
    Case("encoding", "evaluate-list-negative-focal",
         lambda i, o: _eval_folder(i, o, "folder", "data.test_list=negative_focal.txt"),
         2, ("{in}/folder/negative_focal.txt line 2", "focal"), ("{in}/folder",), ("{out}/results.json",)),
    Case("encoding", "evaluate-list-extra-columns",
         lambda i, o: _eval_folder(i, o, "folder", "data.test_list=extra_columns.txt"),
         2, ("{in}/folder/extra_columns.txt line 1", "3 columns at most"), ("{in}/folder",)),
    Case("encoding", "calibrate-utf16-pairs",
         lambda i, o: ["calibrate", "fit", "--pairs", str(i.dir / "utf16.csv"), "--out", str(o / "c.yaml")],
         2, ("{in}/utf16.csv", "UTF-8"), ("{in}/utf16.csv",), ("{out}/c.yaml",)),
    # -- impossible options
    Case("option", "train-hflip-probability-2",
         lambda i, o: ["train", *TRAIN, "data.augment.hflip=2", f"hydra.run.dir={o}"],
         2, ("data.augment.hflip",), (), ("{out}/checkpoints",)),
    Case("option", "train-min-depth-above-max-depth",
         lambda i, o: ["train", *TRAIN, "data.min_depth=5", "data.max_depth=1", f"hydra.run.dir={o}"],
         2, ("data.min_depth=5", "data.max_depth=1"), (), ("{out}/checkpoints",)),
    Case("option", "train-negative-scene-count",
         lambda i, o: ["train", *TRAIN, "data.num_train=-3", f"hydra.run.dir={o}"],
         2, ("data.num_train",), (), ("{out}/checkpoints",)),
    Case("option", "train-seed-not-a-number",
         lambda i, o: ["train", *TRAIN, "seed=abc", f"hydra.run.dir={o}"],
         2, ("seed",), (), ("{out}/checkpoints",)),
    Case("option", "evaluate-min-depth-above-max-depth",
         lambda i, o: ["evaluate", f"ckpt_path={i.ckpt}", *EVAL_SYNTH, "eval.min_depth=5", "eval.max_depth=1",
                       f"hydra.run.dir={o}"],
         2, ("eval.min_depth", "eval.max_depth"), (), ("{out}/results.json",)),
    Case("option", "evaluate-data-min-depth-above-max-depth",
         lambda i, o: ["evaluate", f"ckpt_path={i.ckpt}", *EVAL_SYNTH, "data.min_depth=5", "data.max_depth=1",
                       f"hydra.run.dir={o}"],
         2, ("data.min_depth=5",), (), ("{out}/results.json",)),
    Case("option", "evaluate-unknown-sensitivity-scenario",
         lambda i, o: ["evaluate", f"ckpt_path={i.ckpt}", *EVAL_SYNTH, "eval.sensitivity=true",
                       "eval.sensitivity_scenarios=[fog]", f"hydra.run.dir={o}"],
         2, ("eval.sensitivity_scenarios", "fog"), (), ("{out}/results.json", "{out}/per_image.csv")),
    Case("option", "calibrate-pairs-of-1e200-m",
         lambda i, o: ["calibrate", "fit", "--pairs", str(i.dir / "huge.csv"), "--out", str(i.dir / "calib.yaml")],
         2, ("{in}/huge.csv:2",), ("{in}/huge.csv", "{in}/calib.yaml")),
    Case("option", "calibrate-negative-distance",
         lambda i, o: ["calibrate", "fit", "--pairs", str(i.dir / "negative.csv"), "--out", str(i.dir / "calib.yaml")],
         2, ("{in}/negative.csv:3", "measured"), ("{in}/negative.csv", "{in}/calib.yaml")),
    Case("option", "ground-station-focal-0",
         lambda i, o: _gs(i, "--focal", "0", "--out", str(o / "d.jsonl")),
         2, ("--focal",), (), ("{out}/d.jsonl",)),
    Case("option", "bench-runs-0",
         lambda i, o: ["bench/forward.py", "--models", "depthnet_b0", "--height", str(H), "--width", str(W),
                       "--runs", "0"],
         2, ("--runs",)),
    # -- unwritable outputs (a path "inside" a regular file: unwritable even for root)
    Case("output", "calibrate-out-inside-a-file",
         lambda i, o: ["calibrate", "fit", "--pairs", str(i.dir / "good.csv"), "--out", str(i.dir / "a_file" / "c.yaml")],
         2, ("--out", "{in}/a_file"), ("{in}/a_file", "{in}/good.csv")),
    Case("output", "prepare-nyu-out-is-a-file",
         lambda i, o: ["prepare-nyu", "--labeled", str(i.dir / "labeled.mat"), "--splits", str(i.dir / "splits.mat"),
                       "--out", str(i.dir / "a_file"), "--quiet"],
         2, ("--out", "{in}/a_file"), ("{in}/a_file", "{in}/labeled.mat")),
    Case("output", "ground-station-out-inside-a-file",
         lambda i, o: _gs(i, "--out", str(i.dir / "a_file" / "d.jsonl")),
         2, ("{in}/a_file/d.jsonl",), ("{in}/a_file",)),
    Case("output", "ground-station-summary-inside-a-file",
         lambda i, o: _gs(i, "--summary", str(i.dir / "a_file" / "s.json"), "--out", str(o / "d.jsonl")),
         2, ("{in}/a_file/s.json",), ("{in}/a_file",)),
    Case("output", "export-output-inside-a-file",
         lambda i, o: ["export", f"ckpt_path={i.ckpt}", f"output={i.dir / 'a_file' / 'm.onnx'}", "parity.enabled=false"],
         2, ("{in}/a_file/m.onnx",), ("{in}/a_file", "{in}/b0.pt")),
    Case("output", "evaluate-out-dir-inside-a-file",
         lambda i, o: ["evaluate", f"ckpt_path={i.ckpt}", *EVAL_SYNTH, f"eval.out_dir={i.dir / 'a_file' / 'e'}",
                       f"hydra.run.dir={o}"],
         2, ("{in}/a_file/e",), ("{in}/a_file",)),
    # -- found by trying as a new user would (docs/bad_inputs.md, "Tried as a new user")
    Case("tried", "predict-hfov-negative-ply",
         lambda i, o: _predict(i, o, "--hfov", "-10", "--format", "png16,ply"),
         2, ("--hfov", "-10", "(0, 180)"), (), ("{out}",)),
    Case("tried", "predict-hfov-180", lambda i, o: _predict(i, o, "--hfov", "180"), 2, ("--hfov", "180"), (), ("{out}",)),
    Case("tried", "predict-intrinsics-negative-focal",
         lambda i, o: _predict(i, o, "--intrinsics", "-500,500,48,32", "--format", "ply"),
         2, ("--intrinsics", "focal"), (), ("{out}",)),
    Case("tried", "predict-intrinsics-inf", lambda i, o: _predict(i, o, "--intrinsics", "inf,500,48,32"),
         2, ("--intrinsics", "finite"), (), ("{out}",)),
    Case("tried", "predict-max-depth-nan", lambda i, o: _predict(i, o, "--max-depth", "nan"),
         2, ("--max-depth",), (), ("{out}",)),
    Case("tried", "predict-no-input-file", lambda i, o: _predict(i, o, inputs="nothing"),
         2, ("--input", "{in}/nothing"), (), ("{out}",)),
    Case("tried", "predict-truncated-checkpoint",
         lambda i, o: ["predict", "--model", str(i.dir / "truncated.pt"), "--input", str(i.dir / "imgs"), "--out", str(o)],
         2, ("--model", "{in}/truncated.pt"), ("{in}/truncated.pt",)),
    Case("tried", "ground-station-garbage-detector",
         lambda i, o: _gs(i, "--detector", str(i.dir / "garbage.onnx"), "--out", str(o / "d.jsonl")),
         2, ("{in}/garbage.onnx",), (), ("{out}/d.jsonl", "{out}/d.log")),
    Case("tried", "ground-station-depth-model-as-detector",
         lambda i, o: _gs(i, "--detector", str(i.onnx), "--out", str(o / "d.jsonl")),
         2, ("{in}/b0.onnx", "YOLO"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-commands-unknown-host",
         lambda i, o: _gs(i, "--control", "--commands", "udp://nohost.invalid:9", "--out", str(o / "d.jsonl")),
         2, ("--commands udp://nohost.invalid:9", "nohost.invalid"), (), ("{out}/d.jsonl", "{out}/d.log")),
    Case("tried", "ground-station-negative-score",
         lambda i, o: _gs(i, "--boxes", str(i.dir / "boxes_score_neg.jsonl"), "--out", str(o / "d.jsonl")),
         2, ("{in}/boxes_score_neg.jsonl:2", "score", "-3"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-score-above-1",
         lambda i, o: _gs(i, "--boxes", str(i.dir / "boxes_score_7.jsonl"), "--out", str(o / "d.jsonl")),
         2, ("{in}/boxes_score_7.jsonl:1", "score"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-empty-boxes-file",
         lambda i, o: _gs(i, "--boxes", str(i.dir / "boxes_empty.jsonl"), "--out", str(o / "d.jsonl")),
         2, ("{in}/boxes_empty.jsonl", "empty"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-text-as-checkpoint",
         lambda i, o: _gs(i, "--out", str(o / "d.jsonl"), model=i.dir / "text.pt"),
         2, ("{in}/text.pt", "not a PyTorch checkpoint"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-empty-checkpoint",
         lambda i, o: _gs(i, "--out", str(o / "d.jsonl"), model=i.dir / "empty.pt"),
         2, ("{in}/empty.pt", "empty"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-missing-calibration",
         lambda i, o: _gs(i, "--calibration", str(i.dir / "nope.yaml"), "--out", str(o / "d.jsonl")),
         2, ("{in}/nope.yaml",), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-pitch-200",
         lambda i, o: _gs(i, "--pitch", "200", "--out", str(o / "d.jsonl")), 2, ("--pitch", "200"), (), ("{out}/d.jsonl",)),
    Case("tried", "ground-station-synthetic-size-0x0",
         lambda i, o: _gs(i, "--synthetic-size", "0x0", "--out", str(o / "d.jsonl")),
         2, ("--synthetic-size", "0x0"), (), ("{out}/d.jsonl",)),
    Case("tried", "calibrate-missing-pairs",
         lambda i, o: ["calibrate", "fit", "--pairs", str(i.dir / "nope.csv"), "--out", str(o / "c.yaml")],
         2, ("{in}/nope.csv",), (), ("{out}/c.yaml", "{out}/c.log")),
    Case("tried", "tables-garbage-results",
         lambda i, o: ["tables", str(i.dir / "results_bad.json"), "--out", str(o)], 2, ("{in}/results_bad.json",), (), ("{out}",)),
    Case("tried", "prepare-nyu-negative-border",
         lambda i, o: ["prepare-nyu", "--labeled", str(i.dir / "labeled.mat"), "--splits", str(i.dir / "splits.mat"),
                       "--out", str(o / "nyu"), "--border", "-5", "--quiet"],
         2, ("--border", "-5"), (), ("{out}/nyu",)),
    Case("tried", "evaluate-missing-checkpoint",
         lambda i, o: ["evaluate", f"ckpt_path={i.dir / 'nope.pt'}", *EVAL_SYNTH, f"hydra.run.dir={o}"],
         2, ("ckpt_path", "{in}/nope.pt"), (), ("{out}",)),
    Case("tried", "evaluate-text-as-checkpoint",
         lambda i, o: ["evaluate", f"ckpt_path={i.dir / 'text.pt'}", *EVAL_SYNTH, f"hydra.run.dir={o}"],
         2, ("{in}/text.pt",), (), ("{out}",)),
    Case("tried", "evaluate-checkpoint-left-out",
         lambda i, o: ["evaluate", *EVAL_SYNTH, f"hydra.run.dir={o}"], 2, ("ckpt_path is required",), (), ("{out}",)),
    Case("tried", "evaluate-unknown-key", lambda i, o: ["evaluate", f"ckpt_path={i.ckpt}", "foo=1", f"hydra.run.dir={o}"],
         2, ("foo=1", "+foo=1"), (), ("{out}",)),
    Case("tried", "evaluate-bad-override-syntax",
         lambda i, o: ["evaluate", f"ckpt_path={i.ckpt}", "eval.batch_size=[1", f"hydra.run.dir={o}"],
         2, ("eval.batch_size=[1",), (), ("{out}",)),
    Case("tried", "train-missing-data-root",
         lambda i, o: ["train", *TRAIN, "data=folder", f"data.root={i.dir / 'nowhere'}", f"hydra.run.dir={o}"],
         2, ("{in}/nowhere",), (), ("{out}",)),
    Case("tried", "train-unknown-experiment",
         lambda i, o: ["train", "experiment=nonexistent", f"hydra.run.dir={o}"],
         2, ("experiment=nonexistent", "quickstart"), (), ("{out}",)),
    Case("tried", "export-opset-not-a-number",
         lambda i, o: ["export", f"ckpt_path={i.ckpt}", f"output={o / 'm.onnx'}", "opset=abc", "parity.enabled=false"],
         2, ("opset", "abc"), (), ("{out}/m.onnx",)),
    Case("tried", "export-missing-checkpoint",
         lambda i, o: ["export", f"ckpt_path={i.dir / 'nope.pt'}", f"output={o / 'm.onnx'}"],
         2, ("{in}/nope.pt",), (), ("{out}/m.onnx",)),
    Case("tried", "simulate-unknown-key", lambda i, o: _sim(o, "foo=1"), 2, ("foo=1",), (), ("{out}",)),
    Case("tried", "simulate-unknown-scenario", lambda i, o: _sim(o, "sim=nonexistent"),
         2, ("sim=nonexistent", "walking"), (), ("{out}",)),
    Case("tried", "simulate-garbage-detector", lambda i, o: _sim(o, f"detector={i.dir / 'garbage.onnx'}"),
         2, ("{in}/garbage.onnx",), (), ("{out}",)),
    Case("tried", "simulate-duration-not-a-number", lambda i, o: _sim(o, "sim.duration_s=abc"),
         2, ("sim.duration_s", "abc"), (), ("{out}",)),
    Case("tried", "simulate-image-size-0", lambda i, o: _sim(o, "sim.image_size=[0,0]"),
         2, ("sim.image_size",), (), ("{out}",)),
    Case("tried", "simulate-seed-not-a-number", lambda i, o: _sim(o, "seed=abc"), 2, ("seed", "abc"), (), ("{out}",)),
    Case("tried", "simulate-depth-model-without-path", lambda i, o: _sim(o, "depth=model"),
         2, ("model_path",), (), ("{out}",)),
    # -- the run folder of an earlier training
    Case("run folder", "train-again-into-a-finished-run",
         lambda i, o: ["train", *TRAIN, f"hydra.run.dir={o}"],
         (1, 2), ("resume={run}/checkpoints/last.pt",), ("{run}",), run_dir=True),
    Case("run folder", "refused-resume-keeps-the-run",
         lambda i, o: ["train", *TRAIN, "optim.lr=0.1", f"resume={o / 'checkpoints' / 'last.pt'}", f"hydra.run.dir={o}"],
         (1, 2), ("optim.lr",), ("{run}",), run_dir=True),
]
# fmt: on


def _fill(text: str, i: Inputs, out: Path, run: Path | None) -> str:
    return text.replace("{in}", str(i.dir)).replace("{out}", str(out)).replace("{run}", str(run))


@pytest.mark.parametrize(
    "case",
    [
        pytest.param(c, id=f"{c.kind}: {c.id}", marks=[
            *([pytest.mark.xfail(strict=True, reason=c.xfail)] if c.xfail else []),
            *([pytest.mark.slow] if c.run_dir else []),  # a one-step training first
        ])
        for c in CASES
    ],
)  # fmt: skip
def test_bad_input(case: Case, inputs: Inputs, request, tmp_path):
    out, run = tmp_path / "out", None
    if case.run_dir:
        run = out
        shutil.copytree(request.getfixturevalue("trained_run"), run)
    kept = [Path(_fill(k, inputs, out, run)) for k in case.kept]
    before = snapshot(kept)
    proc = subprocess.run(
        command(case.args(inputs, out)), cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600
    )
    said = message(proc)
    rcs = case.rc if isinstance(case.rc, tuple) else (case.rc,)
    assert proc.returncode in rcs, f"exit status {proc.returncode}, expected {case.rc}:\n{said[-3000:]}"
    argv = case.args(inputs, out)
    if proc.returncode == 2 and not argv[0].endswith(".py"):  # the error boundary's one line
        assert f"depthnet {argv[0]}: error: " in proc.stderr, proc.stderr[-3000:]
        assert "error: error:" not in proc.stderr and "HYDRA_FULL_ERROR" not in proc.stderr
        assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    for name in case.names:
        assert _fill(name, inputs, out, run) in said, f"{name!r} not named:\n{said[-3000:]}"
    assert snapshot(kept) == before, "a file written before the command changed"
    for path in case.absent:
        assert not Path(_fill(path, inputs, out, run)).exists(), f"{path} was written"


# ----------------------------------------------------------------------------- signals


@contextlib.contextmanager
def _sigint_for_children(disposition) -> Iterator[None]:
    """Children started in the block inherit SIGINT as `disposition` whatever this process
    inherited: ``signal.SIG_IGN`` stays ignored through exec (a background job of a
    non-interactive shell, a runner that ignores SIGINT); a handler, here Python's
    ``default_int_handler``, is reset to the default action by exec, so the child's Python
    installs its KeyboardInterrupt (a program run from an interactive shell)."""
    previous = signal.signal(signal.SIGINT, disposition)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _train_until_a_checkpoint(run: Path, cwd: Path, sigint=signal.default_int_handler) -> subprocess.Popen:
    """A long training that writes last.pt every step; returns once the first one is there.
    `sigint`: the SIGINT disposition the training inherits (see `_sigint_for_children`)."""
    args = [*TRAIN, "trainer.max_steps=500", "trainer.ckpt_every_steps=1", f"hydra.run.dir={run}"]
    with _sigint_for_children(sigint):
        proc = subprocess.Popen(
            command(["train", *args]),
            cwd=cwd,
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    deadline = time.monotonic() + 300
    while not (run / "checkpoints" / "last.pt").is_file():
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "no checkpoint after 300 s"
        time.sleep(0.2)
    return proc


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, rc",
    [
        pytest.param(signal.SIGINT, None, id="SIGINT (Ctrl-C)"),
        pytest.param(
            signal.SIGTERM,
            143,
            id="SIGTERM (docker stop)",
        ),
    ],
)
def test_signal_during_training_keeps_the_last_completed_step(sig, rc, tmp_path):
    """The signal comes while step >= 2 runs: last.pt is a whole checkpoint of a completed step,
    no temporary file is left, and the exit status says the run was interrupted."""
    run = tmp_path / "run"
    proc = _train_until_a_checkpoint(run, tmp_path)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    if rc is None:  # Ctrl-C: Python's KeyboardInterrupt, the process ends by SIGINT or exits 130
        assert proc.returncode in (-signal.SIGINT, 130, 1), err[-3000:]
    else:
        assert proc.returncode == rc, f"exit status {proc.returncode}:\n{err[-3000:]}"
    ckpt = torch.load(run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] >= 1
    assert not [p.name for p in (run / "checkpoints").iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_training_started_with_sigint_ignored_keeps_ignoring_it(tmp_path):
    """A training started with SIGINT ignored (``cmd &`` in a script, a runner) honours it, as
    every POSIX program and Python itself do: the terminal's Ctrl-C meant for the foreground does
    not stop it; SIGTERM still does, after saving last.pt (exit 143)."""
    run = tmp_path / "run"
    proc = _train_until_a_checkpoint(run, tmp_path, sigint=signal.SIG_IGN)
    proc.send_signal(signal.SIGINT)
    time.sleep(3)
    assert proc.poll() is None, f"exit status {proc.returncode} after an ignored SIGINT"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, f"exit status {proc.returncode}:\n{err[-3000:]}"
    assert torch.load(run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)["step"] >= 1


# ----------------------------------------------------------------------------- evaluation and a run


@pytest.mark.slow
def test_evaluation_into_the_training_run_keeps_its_files(trained_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    before = snapshot([run])
    proc = subprocess.run(
        command(
            ["evaluate", f"ckpt_path={run / 'checkpoints' / 'last.pt'}", *EVAL_SYNTH, f"hydra.run.dir={run}"]
        ),
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, message(proc)[-3000:]
    after = snapshot([run])
    assert {k: after.get(k) for k in before} == before, "evaluation rewrote files of the training run"
