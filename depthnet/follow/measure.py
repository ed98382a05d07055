"""One measurement of a target: a detector box in a depth map -> distance, D_XY and bearing.

The ground station (`depthnet.station.runner`) and the simulator (`depthnet.sim.loop`) both call
`measure_boxes`, so ``depthnet simulate`` flies the ground station's read-out. Per box:

1. the box is clipped to the frame (`depthnet.distance.clip_box`); a box wholly outside has no
   distance and no bearing (``note`` says why);
2. the read-out D of the clipped box (`depthnet.distance.box_distance`, default the 17-point
   pattern [Part 2 §2.4]);
3. the linear correction D_c = c_o + c_s D when one is given [Part 2 §2.3, eq. 3]
   (`depthnet.follow.correction`);
4. D_XY = D_c cos(pitch + mount offset) [Part 2 eq. 4];
5. the bearing psi_r = atan2(W/2 - x_obj, f_x) of the clipped box centre [Part 2 §2.4]
   (`bearing_rad`, the one pixel-bearing formula of the code), in radians; degrees are made only
   where a person reads them (the JSON lines).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from depthnet.camera import PAPER_FOCAL, PAPER_WIDTH
from depthnet.distance import box_distance, clip_box, horizontal_distance
from depthnet.follow.correction import NOTE_NO_DEPTH, NOTE_OUTSIDE, corrected_distance
from depthnet.follow.types import Detection, Measurement


def bearing_rad(box: Sequence[float], width: float = PAPER_WIDTH, focal: float = PAPER_FOCAL) -> float:
    """psi_r = atan2(W/2 - x_obj, f) of a box (x1, y1, x2, y2) with centre column x_obj: positive
    left of the image centre.

    Defaults: the paper's camera, W = 640 px, f = 700.819 px; pass the frame width and the focal
    scaled to it for other frames.
    """
    return math.atan2(width / 2.0 - box_center_x(box), float(focal))


def box_center_x(box: Sequence[float]) -> float:
    return (float(box[0]) + float(box[2])) / 2.0


def measure_box(
    depth: np.ndarray,
    det: Detection,
    *,
    focal: float,
    readout: str = "17pt",
    pitch_down_deg: float = 0.0,
    mount_offset_deg: float = 0.0,
    correction: Any = None,
) -> Measurement:
    """The `Measurement` of one detection in an HxW depth map (metres); see the module docstring."""
    h, w = depth.shape[:2]
    clipped = clip_box(det.box, (h, w))
    if clipped is None:
        return Measurement(det, None, None, note=NOTE_OUTSIDE)
    raw = box_distance(depth, clipped, readout)
    d, note = corrected_distance(raw, correction)
    if d is None and note is None:
        note = NOTE_NO_DEPTH
    return Measurement(
        det,
        horizontal_distance(d, pitch_down_deg, mount_offset_deg),
        bearing_rad(clipped, w, focal),
        distance=d,
        raw_distance=raw,
        clipped=clipped,
        note=note,
    )


def measure_boxes(depth: np.ndarray, detections: Sequence[Detection], **camera: Any) -> list[Measurement]:
    """`measure_box` for every detection (keyword arguments as there)."""
    return [measure_box(depth, d, **camera) for d in detections]


__all__ = ["bearing_rad", "box_center_x", "measure_box", "measure_boxes"]
