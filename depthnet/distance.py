"""Distance read-outs on a metric depth map for the ground station.

- Read-outs of the distance to the object in a detection box, one registry (`READOUTS`):
  "17pt", the mean depth of 17 points around the box centre [Part 2 §2.4] (the pattern is
  :func:`seventeen_point_pattern`), and "d_min" / "d_avg" / "d_median" over the box's pixels
  [Machkour 2023 §3.1]; the same reducers over a
  segmentation mask (:func:`mask_distance`).
- Horizontal distance D_xy = D cos(theta), theta = pitch + mounting offset (the network's paper,
  eq. 4) and bearing psi = atan2(W/2 - x_obj, f) (the network's paper, §2.4).
- Static-target evaluation table: ARE and CV per true distance (Pan et al., MoNA Bench,
  Drones 2024, eqs. 8-9).

Conventions: depth is HxW (numpy or torch; a leading 1x / 1x1x is squeezed) in metres, and a
pixel is invalid when its depth is <= 0 or non-finite. A box is (x1, y1, x2, y2) in pixel
coordinates where pixel column i spans [i, i+1): the box covers columns floor(x1) ..
ceil(x2) - 1, like a numpy slice for integer corners. Boxes are clipped to the frame. Every
read-out returns None (never NaN) when the box is empty, outside the frame, or holds no valid
depth. Pitch follows `depthnet.camera`: ``pitch_down_deg`` > 0 when the camera looks down.

Adding a read-out is one reducer function and one line in `READOUTS`: a `Readout` names the
samples it reads ("pattern": the 17 points, "pixels": every pixel of the box or mask) and the
reducer applied to the valid ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthnet.arrays import as_hw
from depthnet.scale import coefficient_of_variation

# 17-point pattern: the centre plus two rings of 8 (the 4 axis directions and the 4 diagonals)
# at these fractions of the box half-width / half-height.
RING_FRACTIONS = (0.25, 0.5)
_DIRECTIONS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))


def _depth_2d(depth) -> np.ndarray:
    return as_hw(depth, "depth", dtype=None)  # no full-frame copy: only the samples are converted


def _valid(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    return values[np.isfinite(values) & (values > 0)]


def _pixel_range(box) -> tuple[int, int, int, int]:
    x1, y1, x2, y2 = (float(v) for v in box)
    return math.floor(x1), math.floor(y1), math.ceil(x2), math.ceil(y2)


def clip_box(box, shape: Sequence[int]) -> tuple[float, float, float, float] | None:
    """Clip (x1, y1, x2, y2) to an HxW frame; None when nothing of it is inside."""
    h, w = int(shape[0]), int(shape[1])
    x1, y1, x2, y2 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        return None
    x1, x2 = max(x1, 0.0), min(x2, float(w))
    y1, y2 = max(y1, 0.0), min(y2, float(h))
    if x2 <= x1 or y2 <= y1:
        return None
    return x1, y1, x2, y2


def seventeen_point_pattern(box) -> np.ndarray:
    """(17, 2) int array of (x, y) sample pixels around the centre of ``box``.

    Pattern: the box centre, then two rings of 8 points (axis directions and diagonals) at
    1/4 and 1/2 of the box half-size, i.e. offsets (+-f*w/2, 0), (0, +-f*h/2), (+-f*w/2, +-f*h/2)
    for f in (0.25, 0.5). Every point stays in the central half of the box in each axis, where
    a detected person's torso is; the box's corners and edges, where the background shows
    around the silhouette (between the legs, beside the head), are never sampled. Scaling with
    the box keeps the pattern on the person at any distance. Points are distinct for boxes at
    least 8 px wide and high; for smaller boxes some coincide (all stay inside the box).
    """
    x1, y1, x2, y2 = (float(v) for v in box)
    if not (x2 > x1 and y2 > y1):
        raise ValueError(f"empty box {tuple(box)}: need x2 > x1 and y2 > y1")
    cx, cy = (x1 + x2) / 2.0, (y1 + y2) / 2.0
    hw, hh = (x2 - x1) / 2.0, (y2 - y1) / 2.0
    offsets = [(0.0, 0.0)]
    for f in RING_FRACTIONS:
        offsets += [(dx * f * hw, dy * f * hh) for dx, dy in _DIRECTIONS]
    pts = np.floor(np.asarray(offsets) + [cx, cy]).astype(np.int64)
    px1, py1, px2, py2 = _pixel_range(box)
    pts[:, 0] = np.clip(pts[:, 0], px1, px2 - 1)
    pts[:, 1] = np.clip(pts[:, 1], py1, py2 - 1)
    return pts


def pattern_samples(depth: np.ndarray, box) -> np.ndarray:
    """Depth at the 17 pattern points of a clipped ``box`` (:func:`seventeen_point_pattern`)."""
    pts = seventeen_point_pattern(box)
    return depth[pts[:, 1], pts[:, 0]]


def pixel_samples(depth: np.ndarray, box) -> np.ndarray:
    """Depth at every pixel of a clipped ``box``, flattened."""
    x1, y1, x2, y2 = _pixel_range(box)
    return depth[y1:y2, x1:x2].ravel()


#: sample sets a read-out can read: (HxW depth, clipped box) -> 1-D values
SAMPLERS: dict[str, Callable[[np.ndarray, Any], np.ndarray]] = {
    "pattern": pattern_samples,
    "pixels": pixel_samples,
}


@dataclass(frozen=True)
class Readout:
    """One distance read-out: the samples it reads (a `SAMPLERS` name) and the reducer of the
    valid ones (a non-empty float64 array -> metres)."""

    samples: str
    reduce: Callable[[np.ndarray], float]

    def __call__(self, depth, box) -> float | None:
        """The read-out of ``box`` (clipped to the frame first) on an HxW depth map."""
        d = _depth_2d(depth)
        clipped = clip_box(box, d.shape)
        if clipped is None:
            return None
        v = _valid(SAMPLERS[self.samples](d, clipped))
        return float(self.reduce(v)) if v.size else None


def _mean(v: np.ndarray) -> float:
    return float(v.mean())


def _min(v: np.ndarray) -> float:
    return float(v.min())


def _median(v: np.ndarray) -> float:
    return float(np.median(v))


#: name -> read-out: "17pt" (the network's paper) and d_min / d_avg / d_median (Machkour et al.)
READOUTS: dict[str, Readout] = {
    "17pt": Readout("pattern", _mean),
    "d_min": Readout("pixels", _min),
    "d_avg": Readout("pixels", _mean),
    "d_median": Readout("pixels", _median),
}

BOX_METHODS = tuple(READOUTS)


def box_distance(depth, box, method: str = "17pt") -> float | None:
    """Distance to the object in ``box`` by the read-out `method` of `READOUTS`: "17pt" (mean
    of the valid pattern samples) or "d_min" / "d_avg" / "d_median" over the box's valid pixels.
    The box is clipped to the frame first (the pattern is laid on the visible part)."""
    if method not in READOUTS:
        raise ValueError(f"unknown method {method!r}, expected one of {BOX_METHODS}")
    return READOUTS[method](depth, box)


def mask_distance(depth, mask) -> dict[str, float] | None:
    """Every pixel read-out of `READOUTS` ({d_min, d_avg, d_median}) over the valid depth under
    a boolean HxW ``mask``; None when the mask is empty or holds no valid depth."""
    d = _depth_2d(depth)
    if hasattr(mask, "detach"):
        mask = mask.detach().cpu().numpy()
    m = np.asarray(mask).astype(bool)
    while m.ndim > 2 and m.shape[0] == 1:
        m = m[0]
    if m.shape != d.shape:
        raise ValueError(f"mask shape {m.shape} does not match depth shape {d.shape}")
    v = _valid(d[m])
    if v.size == 0:
        return None
    return {name: float(r.reduce(v)) for name, r in READOUTS.items() if r.samples == "pixels"}


def horizontal_distance(
    d: float | None, pitch_down_deg: float, mount_offset_deg: float = 0.0
) -> float | None:
    """D_xy = D cos(theta), theta = pitch_down_deg + mount_offset_deg (the network's paper,
    eq. 4; pitch positive looking down, `depthnet.camera`); None-safe."""
    if d is None:
        return None
    return float(d) * math.cos(math.radians(pitch_down_deg + mount_offset_deg))


def _get(record, key, default=None):
    if isinstance(record, Mapping):
        return record.get(key, default)
    return getattr(record, key, default)


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def static_target_table(records: Iterable, bin_width: float | None = 0.25) -> tuple[list[dict], str]:
    """Static-target evaluation (Pan et al., MoNA Bench, Drones 2024, Table 1: one target at a
    fixed distance, observed over a sequence of frames).

    ``records``: mappings (or objects) with ``true_distance`` (m), ``estimate`` (m, None when
    the frame gave no read-out) and optionally ``target`` (a label naming the physical target)
    and ``scale``. Records are grouped by ``target`` when given, else by the true distance
    rounded to ``bin_width`` metres (None: exact values; a truth taken from ground-truth
    read-outs differs in every frame, so exact grouping would give one row per frame). Per
    group: n (frames with an estimate), n_missing, mean true distance, mean estimate, ARE =
    mean |est - true| / true over the frames (MoNA Bench eq. 9, a fraction), CV of the estimate
    (percent, population std; computed on est / true, which is the paper's CV of the estimate
    when the truth is fixed and stays meaningful within a bin) and CV of the scale; CVs need at
    least 2 frames. A last row "all" pools every record (ARE; no CV across targets).
    Returns (rows, markdown).
    """
    groups: dict[Any, dict[str, list]] = {}
    for rec in records:
        true = _get(rec, "true_distance")
        if true is None or not math.isfinite(float(true)) or float(true) <= 0:
            raise ValueError(f"record needs a positive true_distance, got {true!r}")
        true = float(true)
        label = _get(rec, "target")
        if label is not None:
            key = (0, str(label))
        elif bin_width:
            key = (1, round(round(true / bin_width) * bin_width, 6))
        else:
            key = (1, true)
        g = groups.setdefault(key, {"true": [], "est": [], "scale": [], "missing": 0})
        est = _get(rec, "estimate")
        if est is None or not math.isfinite(float(est)):
            g["missing"] += 1
        else:
            g["true"].append(true)
            g["est"].append(float(est))
        scale = _get(rec, "scale")
        if scale is not None and math.isfinite(float(scale)):
            g["scale"].append(float(scale))

    def row(name, g, cv=True) -> dict:
        t, e = np.asarray(g["true"], dtype=np.float64), np.asarray(g["est"], dtype=np.float64)
        return {
            "target": name,
            "true_distance": float(t.mean()) if t.size else None,
            "n": int(e.size),
            "n_missing": g["missing"],
            "mean_estimate": float(e.mean()) if e.size else None,
            "are": float(np.mean(np.abs(e - t) / t)) if e.size else None,
            "cv_estimate": coefficient_of_variation(e / t) if cv and e.size else None,
            "cv_scale": coefficient_of_variation(g["scale"]) if cv else None,
        }

    rows = [row(key[1] if key[0] == 0 else f"{key[1]:g} m", groups[key]) for key in sorted(groups)]
    if len(rows) > 1:
        pooled = {"true": [], "est": [], "scale": [], "missing": 0}
        for g in groups.values():
            pooled["true"] += g["true"]
            pooled["est"] += g["est"]
            pooled["missing"] += g["missing"]
        rows.append(row("all", pooled, cv=False))
    lines = [
        "| target | mean true distance (m) | n | missing | mean estimate (m) | ARE (%) | CV estimate (%) | CV scale (%) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        are = None if r["are"] is None else 100.0 * r["are"]
        lines.append(
            f"| {r['target']} | {_fmt(r['true_distance'], '.3f')} | {r['n']} | {r['n_missing']} | {_fmt(r['mean_estimate'], '.3f')} | "
            f"{_fmt(are, '.1f')} | {_fmt(r['cv_estimate'], '.1f')} | {_fmt(r['cv_scale'], '.1f')} |"
        )
    grouping = (
        "target label"
        if any(k[0] == 0 for k in groups)
        else (f"true distance in {bin_width:g} m bins" if bin_width else "exact true distance")
    )
    return rows, "\n".join(
        lines
    ) + f"\n\nGrouped by {grouping}; ARE and CV as in MoNA Bench (Pan et al. 2024; CV over >= 2 frames).\n"


def paired_box_distances(
    pred, gt, box, true_distance: float | None = None
) -> dict[str, tuple[float, float] | None]:
    """(true, estimate) for every read-out of `READOUTS` at one box.

    With a measured ``true_distance`` the estimate is the plain read-out of `pred`. Without
    one the truth is the same read-out of the ground truth `gt`, and the prediction is read
    at the same samples: the 17-point pattern points, or the box pixels, that hold valid
    ground truth (raw depth has holes; averaging the prediction over points the truth lacks
    would compare different things). None for a read-out with nothing to read. Each sample set
    is read once for all the read-outs that use it."""
    p, g = _depth_2d(pred), _depth_2d(gt)
    clipped = clip_box(box, g.shape)
    out: dict[str, tuple[float, float] | None] = {m: None for m in READOUTS}
    if clipped is None:
        return out
    measured = true_distance is not None
    for samples in dict.fromkeys(r.samples for r in READOUTS.values()):
        pv = np.asarray(SAMPLERS[samples](p, clipped), dtype=np.float64)
        ok = np.isfinite(pv) & (pv > 0)
        if not measured:  # read the prediction only where the truth is valid
            gv = np.asarray(SAMPLERS[samples](g, clipped), dtype=np.float64)
            ok &= np.isfinite(gv) & (gv > 0)
        if not ok.any():
            continue
        for name, r in READOUTS.items():
            if r.samples == samples:
                true = float(true_distance) if measured else float(r.reduce(gv[ok]))
                out[name] = (true, float(r.reduce(pv[ok])))
    return out
