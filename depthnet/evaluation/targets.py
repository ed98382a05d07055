"""Static targets of an evaluation: boxes with a known (or ground-truth) distance, read out with
every method of `depthnet.distance.READOUTS`.

Targets come from a JSON-lines file (`load_targets`) or from the synthetic scenes' known boxes
(`synthetic_targets`). Per target and frame a record holds the 17-point estimate against the
truth and every read-out's (true, estimate) pair; `distance_errors` gives the RMSE / ARE per
read-out (Machkour et al., Monocular Based Navigation System for Autonomous Ground Robots Using
Multiple Deep Learning Models, IJCIS 2023, compare d_min and d_avg this way), and
`write_distance_pairs` the (predicted, measured) pairs `depthnet.calibration` fits from.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from depthnet.distance import READOUTS, paired_box_distances
from depthnet.follow.correction import corrected_distance


def target_records_for(
    name: str,
    pred: np.ndarray,
    gt: np.ndarray,
    targets: Sequence[Mapping[str, Any]],
    correction=None,
) -> list[dict[str, Any]]:
    """Static-target records of one image: the 17-point distance as ``estimate`` against
    ``true_distance`` (measured, else the ground-truth read-out at the same samples; see
    `depthnet.distance.paired_box_distances`), and every read-out's (true, estimate) pair under
    ``distances``.

    With a `correction`, each estimate is eq. 3 of the network's paper applied to the read-out
    of the raw map, D_c = c_o + c_s * D (None where D_c <= 0), and ``raw_estimate`` /
    ``raw_distances`` keep the uncorrected read-outs (the input of a calibration fit)."""
    records = []
    for t in targets:
        measured = t.get("true_distance")
        pairs = paired_box_distances(pred, gt, t["box"], None if measured is None else float(measured))
        if pairs["17pt"] is None and measured is None:
            continue  # no valid ground truth under the box: no truth to compare with
        true, raw = pairs["17pt"] if pairs["17pt"] is not None else (float(measured), None)
        rec = {
            "name": name,
            "true_distance": true,
            "estimate": corrected_distance(raw, correction)[0],
            "distances": {
                m: (None if v is None else [v[0], corrected_distance(v[1], correction)[0]])
                for m, v in pairs.items()
            },
        }
        if correction is not None:
            rec["raw_estimate"] = raw
            rec["raw_distances"] = {m: (None if v is None else list(v)) for m, v in pairs.items()}
        if t.get("target") is not None:
            rec["target"] = str(t["target"])
        records.append(rec)
    return records


def distance_errors(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float | int | None]]:
    """Per read-out of `READOUTS`: RMSE (m) and ARE of the estimates against the truth, and n
    (Machkour et al. 2023 report the distance RMSE of d_min and d_avg per scenario)."""
    out = {}
    for m in READOUTS:
        pairs = np.asarray(
            [r["distances"][m] for r in records if r["distances"].get(m) is not None], dtype=np.float64
        )
        if pairs.size == 0:
            out[m] = {"n": 0, "rmse": None, "are": None}
            continue
        err = pairs[:, 1] - pairs[:, 0]
        out[m] = {
            "n": int(len(pairs)),
            "rmse": float(np.sqrt(np.mean(err**2))),
            "are": float(np.mean(np.abs(err) / pairs[:, 0])),
        }
    return out


def write_distance_pairs(path: Path, records: Sequence[Mapping[str, Any]]) -> None:
    """``distance_pairs.csv``: predicted (the uncorrected 17-point read-out), measured (the truth),
    name: the input of ``depthnet calibrate fit --pairs``."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["predicted", "measured", "name"])
        for r in records:
            raw = r.get("raw_estimate", r["estimate"])
            if raw is not None:
                w.writerow([f"{raw:.4f}", f"{r['true_distance']:.4f}", r["name"]])


def load_targets(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Static targets as JSON lines ``{"name": <sample name>, "box": [x1, y1, x2, y2],
    "true_distance": metres (optional: default the ground-truth read-out at the same samples),
    "target": label (optional: groups the frames of one physical target in the table)}``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"eval.targets: file not found: {path}")
    targets: dict[str, list[dict[str, Any]]] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            box = [float(v) for v in rec["box"]]
            if len(box) != 4:
                raise ValueError("box needs 4 numbers")
            targets.setdefault(str(rec["name"]), []).append(
                {"box": box, "true_distance": rec.get("true_distance"), "target": rec.get("target")}
            )
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}:{lineno}: bad target line ({e}): {line[:80]}") from e
    return targets


def synthetic_targets(dataset, min_pixels: int = 200) -> dict[str, list[dict[str, Any]]]:
    """Targets from the synthetic scenes' known boxes: each visible block of at least
    `min_pixels` pixels, true distance = the exact ground-truth 17-point read-out."""
    targets: dict[str, list[dict[str, Any]]] = {}
    for i in range(len(dataset)):
        _, _, meta = dataset.render(i)
        name = dataset[i]["name"] if not hasattr(dataset, "split") else f"{dataset.split}_{i:06d}"
        for b in meta["boxes"]:
            if b["bbox"] is not None and b["pixels"] >= min_pixels and b["kind"] == "block":
                targets.setdefault(name, []).append({"box": b["bbox"], "true_distance": None})
    return targets
