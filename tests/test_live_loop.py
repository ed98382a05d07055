"""The detector and the tracking controller in the ground station's loop, through the CLI:
a tiny planted-output YOLO model (tests/test_detector.py's builder) on non-square frames, the
controller's command in every JSON line and as UDP datagrams on the loopback address."""

from __future__ import annotations

import json
import math
import socket

import cv2
import numpy as np
import pytest
import torch
from test_detector import ROWS, Planted, expected, export, planted

from depthnet.export.exporter import export_onnx
from depthnet.models import build_model
from depthnet.station.cli import main

H, W = 64, 96
SIDE = 64  # the detector's input: frames are letterboxed 96x64 -> 64x43


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("loop")
    depth = d / "b0.onnx"
    export_onnx(build_model("depthnet_b0").eval(), depth)
    detectors = {
        layout: export(Planted(planted(layout, SIDE)), d / f"{layout}.onnx", SIDE) for layout in ("v5", "v8")
    }
    return depth, detectors


@pytest.fixture()
def folder(tmp_path):
    path = tmp_path / "frames"
    path.mkdir()
    rng = np.random.default_rng(0)
    for i in range(5):
        cv2.imwrite(str(path / f"{i:03d}.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return path


def ground_station(tmp_path, *args) -> tuple[list[dict], dict]:
    out, summary = tmp_path / "out.jsonl", tmp_path / "summary.json"
    rc = main([*map(str, args), "--out", str(out), "--summary", str(summary), "--log-every", "0"])
    assert rc == 0
    lines = [json.loads(t) for t in out.read_text().splitlines() if t.strip()]
    return lines, json.loads(summary.read_text())


@pytest.mark.parametrize("layout", ["v5", "v8"])
def test_detector_boxes_in_frame_pixels(models, folder, tmp_path, layout):
    depth, detectors = models
    lines, summary = ground_station(
        tmp_path, "--model", depth, "--source", folder, "--detector", detectors[layout]
    )
    assert len(lines) == 5
    persons = [ROWS[0], ROWS[2], ROWS[4]]  # by score: NMS, the class filter and conf removed the rest
    for line in lines:
        assert [b["label"] for b in line["boxes"]] == ["person"] * 3
        assert [b["score"] for b in line["boxes"]] == pytest.approx([r[2] for r in persons], abs=1e-5)
        for b, row in zip(line["boxes"], persons):
            assert b["box"] == pytest.approx(expected(row, (H, W), SIDE), abs=1e-3)
        assert line["boxes"][0]["distance"] > 0 and line["detect_ms"] > 0
    live = summary["live"]
    assert live["detector_frames"] == 5 and live["detector_errors"] == 0 and live["detector_ms_mean"] > 0


def test_detector_options_and_synthetic_source(models, folder, tmp_path):
    depth, detectors = models
    lines, _ = ground_station(
        tmp_path, "--model", depth, "--source", folder, "--detector", detectors["v8"], "--classes", "car,2"
    )
    assert [b["label"] for b in lines[0]["boxes"]] == ["car"]
    lines, _ = ground_station(
        tmp_path, "--model", depth, "--source", folder, "--detector", detectors["v8"], "--conf", "0.85"
    )
    assert [b["score"] for b in lines[0]["boxes"]] == pytest.approx([0.9], abs=1e-5)
    # the synthetic source's own boxes are replaced; the ground-truth read-out follows the detector's
    lines, _ = ground_station(
        tmp_path, "--model", depth, "--source", "synthetic", "--synthetic-size", "64x96", "--max-frames", "2",
        "--detector", detectors["v8"],
    )  # fmt: skip
    for line in lines:
        assert len(line["boxes"]) == 3
        for b, row in zip(line["boxes"], (ROWS[0], ROWS[2], ROWS[4])):
            assert b["box"] == pytest.approx(expected(row, (H, W), SIDE), abs=1e-3)
        assert all("gt_distance" in b for b in line["boxes"])
    boxes = tmp_path / "boxes.jsonl"
    boxes.write_text("")
    base = ["--model", str(depth), "--source", str(folder), "--out", str(tmp_path / "x.jsonl")]
    assert main(base + ["--detector", str(detectors["v8"]), "--boxes", str(boxes)]) == 2
    assert main(base + ["--detector", str(tmp_path / "yolov3.weights")]) == 2
    assert main(base + ["--track-label", "person"]) == 2
    with pytest.raises(SystemExit):
        main(base + ["--classes", "unicorn"])


def test_controller_fields_and_udp_commands(models, folder, tmp_path):
    depth, detectors = models
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        url = f"udp://127.0.0.1:{rx.getsockname()[1]}"
        lines, summary = ground_station(
            tmp_path,
            *("--model", depth, "--source", folder, "--detector", detectors["v8"], "--commands", url),
            *("--tracker", "off"),  # without ids the controller takes the highest score
            *("--setpoint-hz", "200"),  # setpoints between the frames of this short run, whatever its speed
        )
        datagrams = []  # every setpoint of the run (20 Hz) and the landing, already queued
        rx.settimeout(0.5)
        try:
            while True:
                datagrams.append(json.loads(rx.recvfrom(65536)[0]))
        except TimeoutError:
            pass
    controls = [line["control"] for line in lines]
    assert [c["mode"] for c in controls] == ["SEARCH", "SEARCH", "TRACK", "TRACK", "TRACK"]
    assert [c["switched"] for c in controls] == [False, False, True, False, False]
    assert [(c["detect_count"], c["not_detect_count"]) for c in controls] == [
        (1, 0),
        (2, 0),
        (0, 0),
        (1, 0),
        (2, 0),
    ]
    for line, c in zip(lines, controls):
        assert c["reference"] == "body" and "schema" not in c
        if c["mode"] == "SEARCH":
            assert c["hold"] and c["target"] is None and (c["psi_c"], c["x_c"], c["y_c"]) == (0.0, 0.0, 0.0)
            continue
        box = line["boxes"][c["target"]]
        assert c["target"] == 0 and c["box"] == box["box"] and c["label"] == "person"  # the highest score
        assert c["psi_r"] == pytest.approx(math.radians(box["bearing"]), abs=1e-5)  # JSON rounds
        assert c["d_xy"] == pytest.approx(box["horizontal_distance"], abs=1e-4)
        assert c["psi_c"] == pytest.approx(c["psi_r"])  # K_psi = 1, body frame: psi_d = 0
        step = c["d_xy"] - 2.0  # p_c = p_t - D_desired * line of sight, p_d = 0
        assert (c["x_c"], c["y_c"]) == pytest.approx(
            (step * math.cos(c["psi_r"]), step * math.sin(c["psi_r"]))
        )
        assert not c["hold"]
    # --commands is --drone udp://: the supervised velocity at the setpoint rate, each datagram with
    # the latest frame's command as its line shows it (``frame``: that frame's index), then landing
    assert datagrams and datagrams[-1]["action"] == "land" and datagrams[-1]["v_hold"] is True
    by_frame = {line["frame"]: c for line, c in zip(lines, controls)}
    carried = [d for d in datagrams if "schema" in d]
    assert carried and {d["frame"] for d in carried} <= set(by_frame)
    velocity = ("vx", "vy", "vz", "yaw_rate", "v_frame", "v_hold", "action")
    for d in datagrams:
        assert math.hypot(d["vx"], d["vy"]) <= 0.5 + 1e-9 and (d["v_hold"] or d["v_frame"] == "body")
    for d in carried:
        c = {k: v for k, v in by_frame[d["frame"]].items() if k != "safety"}
        assert d.pop("schema") == "depthnet.command/1"
        assert {k: v for k, v in d.items() if k not in velocity and k != "frame"} == c
    live = summary["live"]
    assert summary["setpoints_sent"] == len(datagrams) and live["mode_switches"] == 1
    assert live["control_modes"] == {"SEARCH": 2, "TRACK": 3} and live["final_mode"] == "TRACK"


def test_controller_label_filter_and_gains(models, folder, tmp_path):
    depth, detectors = models
    common = [
        "--model",
        depth,
        "--source",
        folder,
        "--detector",
        detectors["v8"],
        "--classes",
        "all",
        "--control",
        *("--tracker", "off"),  # without ids the controller takes the highest score
    ]
    lines, _ = ground_station(tmp_path, *common)
    assert lines[-1]["boxes"][0]["label"] == "car" and lines[-1]["control"]["label"] == "car"
    lines, _ = ground_station(
        tmp_path, *common, "--track-label", "person", "--k-psi", "0.5", "--d-desired", "1.5", "--k-p", "2"
    )
    c = lines[-1]["control"]
    assert c["target"] == 1 and c["label"] == "person"  # the car comes first in the boxes
    assert c["psi_c"] == pytest.approx(0.5 * c["psi_r"])
    step = 2.0 * c["d_xy"] - 1.5
    assert (c["x_c"], c["y_c"]) == pytest.approx((step * math.cos(c["psi_r"]), step * math.sin(c["psi_r"])))
