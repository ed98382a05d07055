"""Several people in the simulator: who is where, which of them the camera sees, the boxes a
detector would give, the tracker, and whom the drone followed.

Person 0 is the scenario's ``pedestrian`` (the target); ``people`` adds bystanders, each with a
path like the pedestrian's (`depthnet.sim.world.PedestrianConfig`: start, waypoints, speed,
loop, start time) and clothes of its own (drawn from the seed).

Boxes (`People.boxes`): per person the tight box of its visible pixels in the renderer's
instance mask, so a person hidden behind another (or behind furniture) has no box or a partial
one. Partial: when the occluder splits the visible columns, the box covers the widest run of
them (a detector sees one side of the person). ``boxes.min_visible`` (0: every visible pixel
counts) drops a box whose width is less than that fraction of a person's width at the box's
height (0.29 of the height facing the camera): a detector misses a sliver. With a YOLO detector
its boxes are used instead and matched to the people by IoU >= 0.5 (for the metrics only).

The detector model (``boxes``; `BoxNoiseConfig.preset("perturbed")`): every edge jittered by
N(0, ``jitter`` x box height), each box missed with probability ``miss_prob`` (on top of the
scenario's frame drops, ``detection.drop_prob``), Poisson(``false_positives``) false boxes per
frame of a person's shape anywhere in the frame, whole frames dropped with probability 0.1, and scores 0.9 - |N(0, ``score_sigma``)| times
the visible fraction (a partly hidden person scores low: the tracker's second association).
Without noise the true boxes score 1, as before.

The metrics (`identity_summary`, merged into the run's summary): ``identity_switches`` (the
followed track id, or the person under it, changes from one followed step to the next within
a TRACK phase; a false box under the track is not a person and counts in ``false_box_s``),
``wrong_target_s`` (simulated time spent following another person), ``false_box_s`` (time
spent following a false box: the target's track matched to a false positive over it),
``target_reacquired`` (None: the target was never lost, 3 steps in a row not followed, after it
was first followed; True: it was lost and followed again; False: lost at the end of the run).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from depthnet.follow.controller import TRACK
from depthnet.follow.tracker import ByteTracker, TrackerConfig, iou_matrix
from depthnet.follow.types import Detection
from depthnet.sim.world import PedestrianConfig, PedestrianPath
from depthnet.synthetic import pedestrian

PERSON_ASPECT = 0.29  # width / height of a person facing the camera (0.50 m / 1.70 m)
PERTURBED_DROP = 0.1
PRESETS = {
    "true": {},
    "perturbed": {"jitter": 0.03, "miss_prob": 0.1, "false_positives": 0.3, "score_sigma": 0.1},
}


@dataclass
class BoxNoiseConfig:
    """The detector model of the simulator's boxes (module docstring)."""

    jitter: float = 0.0
    miss_prob: float = 0.0
    false_positives: float = 0.0
    score_sigma: float = 0.0
    min_visible: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = float(getattr(self, f.name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"sim.boxes.{f.name} must be a finite number >= 0, got {v}")
            setattr(self, f.name, v)
        if self.miss_prob > 1:
            raise ValueError(f"sim.boxes.miss_prob must be in [0, 1], got {self.miss_prob}")

    @property
    def noisy(self) -> bool:
        return bool(self.jitter or self.miss_prob or self.false_positives or self.score_sigma)

    @classmethod
    def preset(cls, name: str, base: BoxNoiseConfig | None = None) -> BoxNoiseConfig:
        """``true`` (the scenario's own) or ``perturbed`` (PRESETS) over ``base``'s values."""
        if name not in PRESETS:
            raise ValueError(f"boxes must be one of {sorted(PRESETS)}, got {name!r}")
        d = {f.name: getattr(base, f.name) for f in fields(cls)} if base is not None else {}
        return cls(**{**d, **PRESETS[name]})


def with_boxes(sim: Any, boxes: Any) -> Any:
    """The `SimConfig` with the top-level ``boxes`` key applied: ``true`` (or True) keeps the
    scenario's boxes, ``perturbed`` the detector model of PRESETS over them and frames dropped
    whole with probability ``PERTURBED_DROP`` at least (the scenario's ``detection.drop_prob``)."""
    name = "true" if boxes is True or boxes is None else str(boxes).lower()
    if name not in PRESETS:
        raise ValueError(f"boxes: expected one of {sorted(PRESETS)}, got {boxes!r}")
    if name != "true":
        sim.boxes = BoxNoiseConfig.preset(name, sim.boxes)
        sim.detection.drop_prob = max(sim.detection.drop_prob, PERTURBED_DROP)
    return sim


def visible_boxes(meta: dict[str, Any], n: int, min_box_px: int, min_visible: float) -> list:
    """Per person p < n: [box, visible fraction] of its visible pixels (widest run of visible
    columns) or None (module docstring)."""
    inst = meta.get("instance")
    out: list = []
    for p in range(n):
        info = meta["people"][p]
        if inst is None or info.get("bbox") is None:
            out.append(None)
            continue
        x0, y0, x1, y1 = info["bbox"]
        mask = inst[y0:y1, x0:x1] == -2 - p
        cols = mask.any(0)
        edges = np.flatnonzero(np.diff(np.r_[0, cols.astype(np.int8), 0]))
        runs = list(zip(edges[::2], edges[1::2]))
        a, b = max(runs, key=lambda r: r[1] - r[0])
        rows = np.flatnonzero(mask[:, a:b].any(1))
        box = [float(x0 + a), float(y0 + rows[0]), float(x0 + b), float(y0 + rows[-1] + 1)]
        w, h = box[2] - box[0], box[3] - box[1]
        frac = min(1.0, w / max(PERSON_ASPECT * h, 1e-6))
        if w < min_box_px or h < min_box_px or frac < min_visible:
            out.append(None)
        else:
            out.append([box, frac])
    return out


class People:
    """The bystanders' paths and clothes, the boxes of everybody, the tracker (module docstring)."""

    def __init__(
        self,
        configs: Sequence[Any],
        room: Any,
        noise: BoxNoiseConfig,
        tracker: TrackerConfig | None,
        seed: np.random.SeedSequence,
        face: tuple[float, float] | None = None,
    ) -> None:
        cfgs = [c if isinstance(c, PedestrianConfig) else PedestrianConfig(**dict(c)) for c in configs]
        colour_ss, self.noise_ss = seed.spawn(2)
        self.paths = [PedestrianPath(c, face=face) for c in cfgs]
        for k, path in enumerate(self.paths):
            for i, p in enumerate(path.points):
                if not room.contains(tuple(p), margin=0.3):
                    raise ValueError(
                        f"sim.people[{k}] path point {i} {tuple(p)} is not inside the room {room.size}"
                    )
        self.colors = [pedestrian(0, 0, seed=s)["colors"] for s in colour_ss.spawn(len(cfgs))]
        self.noise = noise
        self.rng = np.random.default_rng(self.noise_ss)
        self.tracker = ByteTracker(tracker) if tracker is not None else None
        self.last_yaw: float | None = None

    def persons(self, t: float) -> list[dict[str, Any]]:
        """The bystanders' `pedestrian` dicts at time ``t``."""
        out = []
        for path, colors in zip(self.paths, self.colors):
            x, y, heading, _ = path.state(t)
            p = pedestrian(x, y, heading, height=path.cfg.height, seed=0)
            p["colors"] = colors
            out.append(p)
        return out

    def boxes(self, meta: dict[str, Any], frame: np.ndarray, detector: Any, min_box_px: int):
        """(detections, person index of each, -1 for a false box; visible boxes per person)."""
        n = len(meta["people"])
        vis = visible_boxes(meta, n, min_box_px, self.noise.min_visible)
        if detector is not None:
            dets = list(detector.detect(frame))
            return dets, match_people(dets, vis), vis
        cfg, rng = self.noise, self.rng
        h, w = frame.shape[:2]
        dets, who = [], []
        for p, v in enumerate(vis):
            if v is None or (cfg.miss_prob and rng.random() < cfg.miss_prob):
                continue
            box, frac = v
            score = 1.0
            if cfg.noisy:
                bh = box[3] - box[1]
                box = [b + rng.normal(0.0, cfg.jitter * bh) if cfg.jitter else b for b in box]
                box = _clip(box, w, h)
                score = float(np.clip((0.9 - abs(rng.normal(0.0, cfg.score_sigma))) * frac, 0.05, 1.0))
            if box is not None:
                dets.append(Detection(tuple(box), "person", score))
                who.append(p)
        for _ in range(int(rng.poisson(cfg.false_positives)) if cfg.false_positives else 0):
            bh = rng.uniform(0.2, 0.8) * h
            bw = PERSON_ASPECT * bh * rng.uniform(0.7, 1.3)
            x, y = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
            dets.append(Detection((x, y, x + bw, y + bh), "person", float(rng.uniform(0.3, 0.75))))
            who.append(-1)
        return dets, who, vis

    def track(
        self, dets: list[Detection], yaw: float | None, meta: dict[str, Any], frame: np.ndarray
    ) -> list:
        """The tracker's ids on the boxes (unchanged without a tracker); the camera's yaw change
        since the last step compensates the predictions (no yaw known: none)."""
        if self.tracker is None:
            return dets
        known = yaw is not None and self.last_yaw is not None
        change = math.remainder(yaw - self.last_yaw, 2 * math.pi) if known else None
        self.last_yaw = yaw
        return self.tracker.update(
            dets, camera_yaw_change=change, focal=float(meta["fx"]), cx=float(meta["cx"]), image=frame
        )


def _clip(box: list[float], w: int, h: int) -> list[float] | None:
    x1, y1, x2, y2 = max(0.0, box[0]), max(0.0, box[1]), min(float(w), box[2]), min(float(h), box[3])
    return [x1, y1, x2, y2] if x2 - x1 >= 2 and y2 - y1 >= 2 else None


def match_people(dets: Sequence[Detection], vis: Sequence[Any]) -> list[int]:
    """The person of each detector box: the visible person box with the best IoU >= 0.5, else -1."""
    people = [(p, v[0]) for p, v in enumerate(vis) if v is not None]
    if not dets or not people:
        return [-1] * len(dets)
    iou = iou_matrix(np.array([d.box for d in dets]), np.array([b for _, b in people]))
    return [people[int(j)][0] if iou[i, j] >= 0.5 else -1 for i, j in enumerate(iou.argmax(1))]


def identity_summary(trace: Sequence[dict[str, Any]], lost_steps: int = 3) -> dict[str, Any]:
    """``identity_switches``, ``wrong_target_s``, ``target_reacquired`` (module docstring) from
    the trace's ``mode``, ``track_id``, ``target_person`` (None: nobody followed) and ``dt``; the
    target counts as lost after ``lost_steps`` steps in a row without following it."""
    switches, wrong, false, last = 0, 0.0, 0.0, None
    followed, gap = False, 0
    reacquired: bool | None = None
    for r in trace:
        who = r.get("target_person")
        if r["mode"] != TRACK:
            last = None
        elif who is not None and who >= 0:
            key = (r.get("track_id"), who)
            switches += last is not None and key != last
            last = key
        if who is not None and who > 0:
            wrong += float(r["dt"])
        elif who is not None and who < 0:
            false += float(r["dt"])
        if who == 0:
            if followed and gap >= lost_steps:
                reacquired = True
            followed, gap = True, 0
        elif followed:
            gap += 1
    if followed and gap >= lost_steps:
        reacquired = False  # lost at the end
    return {
        "identity_switches": int(switches),
        "wrong_target_s": round(wrong, 4),
        "false_box_s": round(false, 4),
        "target_reacquired": reacquired,
    }


__all__ = [
    "PRESETS",
    "BoxNoiseConfig",
    "People",
    "identity_summary",
    "match_people",
    "visible_boxes",
    "with_boxes",
]
