"""The follow core (depthnet.follow): one measurement shared by the ground station and the
simulator, and a core that imports without torch, OpenCV, ONNX Runtime, OpenVINO, hydra or
matplotlib."""

from __future__ import annotations

import io
import math
import pkgutil
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import depthnet.follow
from depthnet.calibration import LinearCorrection
from depthnet.follow.controller import ControllerConfig, TrackingController
from depthnet.follow.measure import bearing_rad, measure_boxes
from depthnet.follow.types import Detection, Measurement
from depthnet.sim import SimConfig, Simulation
from depthnet.station import live
from depthnet.station.runner import RunnerOptions, box_record, run
from depthnet.station.sources import Frame, FrameSource

ROOT = Path(__file__).resolve().parents[1]
H, W = 60, 80
FOCAL = 58.0
PITCH = 8.0
CORRECTION = LinearCorrection(0.1, 0.95)
#: inside; crossing the left edge; crossing the bottom-right corner; wholly outside (right)
BOXES = [
    (20.0, 10.0, 40.0, 50.0),
    (-15.0, 5.0, 12.0, 45.0),
    (60.0, 30.0, 95.0, 75.0),
    (85.0, 5.0, 99.0, 40.0),
]


class KnownDepth:
    """A depth model whose raw map is given."""

    def __init__(self, depth: np.ndarray) -> None:
        self.depth = depth
        self.meta = SimpleNamespace(correction=None, model_name="known", precision="fp32", max_depth=10.0)
        self.path, self.providers = Path("known.onnx"), ["stub"]

    def predict(self, frame: np.ndarray) -> np.ndarray:
        return self.depth.copy()


class OneFrame(FrameSource):
    name = "one"

    def __iter__(self):
        yield Frame(
            0, 0.0, np.full((H, W, 3), 90, np.uint8), None, [Detection(b, "person", 0.9) for b in BOXES]
        )


class Recording(TrackingController):
    """The controller, recording the measurements it is given."""

    def __init__(self, config) -> None:
        super().__init__(config)
        self.seen: list = []

    def step(self, t, drone_pose, measurements):
        self.seen.append(list(measurements))
        return super().step(t, drone_pose, measurements)


def depth_map() -> np.ndarray:
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float32)
    depth = 1.5 + 3.0 * (rows / H) ** 2 + cols / W
    depth[25:35, 22:30] = 0.0  # invalid pixels inside the first box
    return depth


def test_ground_station_and_simulator_measure_the_same():
    depth = depth_map()
    # the ground station: its runner, with the follow step on, in the body frame
    controller = Recording(ControllerConfig(frame="body", offset="bearing"))
    out = io.StringIO()
    run(
        KnownDepth(depth),
        OneFrame(),
        out=out,
        log=io.StringIO(),
        options=RunnerOptions(
            pitch_down_deg=PITCH, focal_px=FOCAL, correction=CORRECTION, readout="17pt", log_every=0
        ),
        tracking=live.Tracking(controller=controller),
    )
    (station,) = controller.seen
    # the simulator: its own measure step on the same depth map and boxes
    sim = Simulation(SimConfig(image_size=(H, W), readout="17pt", drone={"pitch_down_deg": PITCH}))
    sim.depth = SimpleNamespace(correction=CORRECTION)
    dets = [Detection(b, "person", 0.9) for b in BOXES]
    simulated = [m for m in sim.measure(depth, dets, FOCAL) if m.bearing is not None]

    assert station == simulated  # identical, field by field, unrounded
    assert len(station) == 3  # the box wholly outside the frame is no candidate in either
    left, corner = station[1], station[2]
    assert left.clipped[0] == 0.0 and left.bearing == bearing_rad((0.0, 5.0, 12.0, 45.0), W, FOCAL)
    assert corner.clipped[2:] == (float(W), float(H))
    assert all(isinstance(m, Measurement) and m.d_xy is not None for m in station)
    assert station[0].d_xy == pytest.approx(station[0].distance * math.cos(math.radians(PITCH)))
    assert station[0].distance == pytest.approx(0.1 + 0.95 * station[0].raw_distance)

    # the JSON lines are the same measurements, rounded for the reader
    line = __import__("json").loads(out.getvalue().splitlines()[0])
    all_meas = measure_boxes(
        depth, dets, focal=FOCAL, readout="17pt", pitch_down_deg=PITCH, correction=CORRECTION
    )
    expected = [box_record(m, readout="17pt", corrected=True) for m in all_meas]
    assert line["boxes"] == expected
    assert expected[3]["bearing"] is None and expected[3]["distance"] is None
    assert expected[3]["distance_note"] == "box empty or outside the frame"


def test_a_box_crossing_the_frame_edge_is_measured_on_its_clipped_part():
    depth = depth_map()
    (m,) = measure_boxes(depth, [Detection((-40.0, 10.0, 20.0, 50.0))], focal=FOCAL)
    # the bearing of the visible part's centre (x = 10), not of the unclipped box (x = -10)
    assert m.bearing == pytest.approx(math.atan2(W / 2 - 10.0, FOCAL))
    assert m.bearing != pytest.approx(math.atan2(W / 2 + 10.0, FOCAL))


BLOCKED = ("torch", "cv2", "onnxruntime", "openvino", "hydra", "omegaconf", "matplotlib", "onnx")


def test_every_follow_module_imports_without_heavy_dependencies():
    modules = sorted(f"depthnet.follow.{m.name}" for m in pkgutil.iter_modules(depthnet.follow.__path__))
    assert {"depthnet.follow.types", "depthnet.follow.measure", "depthnet.follow.controller"} <= set(modules)
    child = textwrap.dedent(
        f"""
        import importlib, importlib.abc, sys

        BLOCKED = {BLOCKED!r}

        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ModuleNotFoundError(f"blocked: {{name}}")
                return None

        sys.meta_path.insert(0, Block())
        for name in {modules!r}:
            importlib.import_module(name)
        print("ok", sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", child],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok []"


def test_one_pixel_bearing_formula_in_the_code():
    """atan2(W/2 - x, f), the pixel bearing, is written once: depthnet/follow/measure.py."""
    pixel_bearing = re.compile(r"(math\.atan2|np\.arctan2)\(\s*\(?\s*([\w.]*width|w|W)\s*/\s*2")
    hits = [
        f"{path.relative_to(ROOT)}:{i}"
        for path in sorted((ROOT / "depthnet").rglob("*.py"))
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if pixel_bearing.search(line.split("#")[0])
    ]
    assert [h.split(":")[0] for h in hits] == ["depthnet/follow/measure.py"], hits
