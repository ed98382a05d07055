"""The ONNX deployment path never imports torch: the deploy modules, and the ground station CLI
run on an exported model over a folder of frames, in a fresh interpreter."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import torch

from depthnet.export.exporter import export_onnx
from depthnet.models import build_model

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent(
    """
    import json, sys

    import depthnet.runtime, depthnet.station.cli, depthnet.station.runner, depthnet.station.sources

    imported = "torch" in sys.modules
    model, folder, boxes, out, summary = sys.argv[1:]
    rc = depthnet.station.cli.main(
        ["--model", model, "--source", folder, "--boxes", boxes, "--out", out, "--summary", summary,
         "--log-every", "0"]
    )
    print(json.dumps({"rc": rc, "torch_after_import": imported, "torch_at_end": "torch" in sys.modules}))
    """
)


def test_ground_station_on_an_onnx_model_never_imports_torch(tmp_path):
    torch.manual_seed(0)
    model = tmp_path / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), model)
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 256, (64, 96, 3), dtype=np.uint8))
    boxes = tmp_path / "boxes.jsonl"
    boxes.write_text(json.dumps({"frame": 1, "boxes": [{"x1": 10, "y1": 10, "x2": 50, "y2": 60}]}) + "\n")
    out, summary = tmp_path / "out.jsonl", tmp_path / "summary.json"

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    child = subprocess.run(
        [sys.executable, "-c", CHILD, str(model), str(folder), str(boxes), str(out), str(summary)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    assert child.returncode == 0, child.stderr
    result = json.loads(child.stdout.strip().splitlines()[-1])
    assert result == {"rc": 0, "torch_after_import": False, "torch_at_end": False}, child.stderr
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [line["frame"] for line in lines] == [0, 1, 2]
    assert lines[1]["boxes"][0]["distance"] > 0
    assert json.loads(summary.read_text())["frames_processed"] == 3
