"""A multi-object tracker with identities (ByteTrack-style), pure numpy (scipy when installed).

Each frame's detections (`depthnet.follow.types.Detection`, boxes without identity) go through
`ByteTracker.update`, which returns copies of them with ``track_id`` set for the boxes that
belong to a confirmed track (None otherwise: a box seen once, a false positive left alone). The
design is ByteTrack's (Zhang et al., ECCV 2022 §3): tracks are Kalman-predicted boxes matched to
the detections by IoU with an optimal assignment, in two rounds:

1. the high-score boxes (``score >= high_score``) against every confirmed track, tracked or lost
   (a lost track is one unmatched in earlier frames, kept for ``track_buffer`` frames so that
   a person hidden for a while gets its id back), accepted when IoU >= ``match_iou``;
   then, with the frame's image, the high-score boxes left against the lost tracks left by
   appearance alone (below);
2. the low-score boxes (``low_score <= score < high_score``: partly hidden people, blurred
   frames) against the tracks still unmatched that were tracked in the last frame, accepted when
   IoU >= ``low_match_iou``; low-score boxes never start a track;
3. the tentative tracks (seen once) against the high-score boxes left, IoU >= ``tentative_iou``;
   a tentative track unmatched is dropped, one matched ``min_hits`` times is confirmed and gets
   its id (the tracks of the first frame are confirmed at once, as in ByteTrack);
4. a high-score box still unmatched with ``score >= new_score`` starts a tentative track.

Two gates refuse an IoU pair whatever its overlap: a box whose height differs from the track's
predicted one by more than ``max_scale_change`` times (a small false box inside a person's, a
near person's box over a far one's), and, with the image, one of another appearance (below).
After matching, a lost track that overlaps a tracked one by IoU >= ``duplicate_iou`` is a
duplicate of the same object: the younger of the two is dropped (ByteTrack's rule).

A box without a score (the simulator's true boxes, a boxes file without scores) counts as
score 1. Track ids are 1, 2, 3, ... in order of confirmation and never reused.

Kalman filter: constant velocity on (cx, cy, w, h), per frame (not per second: the frame rate is
what the detector gives), the noise scaled with the box height as in SORT / ByteTrack. A lost
track keeps being predicted with its velocity damped by ``lost_damping`` per frame (a hidden
person has most likely stopped being where the motion model would put it), and for matching its
box is widened by ``lost_grow`` per lost frame (up to twice its size): the longer it is lost,
the farther from its last place it may reappear.

Appearance (with ``image=`` the frame, BGR or RGB, HxWx3 uint8): each confirmed track keeps a
colour descriptor of its box, the 8x8 histogram of the chromaticities r = R / (R+G+B),
g = G / (R+G+B), over the torso region (the middle half of the box's width, 20-55 % of its
height), averaged over its matches (weight ``appearance_ema`` for the newest). An IoU pair
whose descriptors are farther apart than ``appearance_gate`` is refused (the box of a nearer
person who walked in front of a hidden one overlaps the hidden one's prediction). A lost track is
matched to a box that IoU could not place when the Bhattacharyya distance of their descriptors
is at most ``appearance_max`` (0: identical, 1: disjoint); this is what brings a person back after
the drone turned while it was hidden (BoT-SORT fuses a re-identification network's embedding the
same way; a colour histogram needs no network and tells clothes apart, not faces).

Camera rotation: the tracker works in pixels, so a drone that turns moves every box. With the
drone's yaw change since the last frame (``camera_yaw_change``, rad, counter-clockwise positive,
from odometry) and the focal length, `update` shifts the predictions of every track by the pixel
motion of a pure rotation about the vertical axis before matching: BoT-SORT's camera-motion
compensation (Aharon et al. 2022 §3.2), from the drone's yaw instead of image registration.

The assignment is `scipy.optimize.linear_sum_assignment` when scipy is installed, else the
shortest-augmenting-path solver of this module (`assign`; the same optimum, tested against
scipy): the follow core runs in the base install, which has no scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from depthnet.follow.types import Detection

try:  # the optimal assignment: scipy's when installed
    from scipy.optimize import linear_sum_assignment as _scipy_lsa
except ImportError:  # pragma: no cover - exercised in the base install
    _scipy_lsa = None

TENTATIVE, TRACKED, LOST = "tentative", "tracked", "lost"


@dataclass
class TrackerConfig:
    """Thresholds of `ByteTracker` (module docstring); defaults close to ByteTrack's."""

    high_score: float = 0.5
    low_score: float = 0.1
    new_score: float = 0.6
    match_iou: float = 0.2  # ByteTrack's match_thresh 0.8 on 1 - IoU
    low_match_iou: float = 0.5
    tentative_iou: float = 0.3
    min_hits: int = 2
    track_buffer: int = 30  # frames a lost track is kept
    lost_damping: float = 0.8
    lost_grow: float = 0.05
    appearance_max: float = 0.3  # Bhattacharyya distance accepted for a lost track (with image=)
    appearance_ema: float = 0.2
    appearance_gate: float = 0.7  # Bhattacharyya distance above which an IoU pair is refused
    max_scale_change: float = 1.6  # box height ratio above which an IoU pair is refused
    duplicate_iou: float = 0.7

    def __post_init__(self) -> None:
        for name in ("high_score", "low_score", "new_score", "match_iou", "low_match_iou", "tentative_iou"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"tracker.{name} must be in [0, 1], got {v}")
        if self.low_score > self.high_score:
            raise ValueError(f"tracker.low_score {self.low_score} exceeds high_score {self.high_score}")
        if self.min_hits < 1 or self.track_buffer < 0:
            raise ValueError(
                f"tracker.min_hits must be >= 1 and track_buffer >= 0, got {self.min_hits}, {self.track_buffer}"
            )


# ----------------------------------------------------------------------------- assignment
def assign(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a minimum-cost assignment of a rectangular cost matrix (every row
    matched when rows <= columns, else every column), as `scipy.optimize.linear_sum_assignment`.

    Shortest augmenting paths with potentials (the Jonker-Volgenant form of the Hungarian
    method), O(n^2 m); the matrices here are a few tracks by a few boxes."""
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"cost must be a 2-D matrix, got shape {c.shape}")
    transposed = c.shape[0] > c.shape[1]
    if transposed:
        c = c.T
    n, m = c.shape
    if n == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    if not np.isfinite(c).all():
        raise ValueError("cost matrix has non-finite entries")
    u, v = np.zeros(n + 1), np.zeros(m + 1)
    match = np.zeros(m + 1, dtype=np.intp)  # column j (1-based) -> row (1-based), 0 free
    way = np.zeros(m + 1, dtype=np.intp)
    for i in range(1, n + 1):
        match[0], j0 = i, 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = match[j0]
            free = ~used[1:]
            reduced = c[i0 - 1] - u[i0] - v[1:]
            better = free & (reduced < minv[1:])
            minv[1:][better] = reduced[better]
            way[1:][better] = j0
            cand = np.where(free, minv[1:], np.inf)
            j1 = int(np.argmin(cand)) + 1
            delta = cand[j1 - 1]
            u[match[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if match[j0] == 0:
                break
        while j0:  # augment along the path
            j1 = way[j0]
            match[j0] = match[j1]
            j0 = j1
    cols = np.nonzero(match[1:])[0]
    rows = match[1:][cols] - 1
    order = np.argsort(rows)
    rows, cols = rows[order], cols[order]
    if transposed:
        rows, cols = cols, rows
        order = np.argsort(rows)
        rows, cols = rows[order], cols[order]
    return rows.astype(np.intp), cols.astype(np.intp)


def linear_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's `linear_sum_assignment` when installed, else `assign`."""
    if _scipy_lsa is not None:
        return _scipy_lsa(cost)
    return assign(cost)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box of ``a`` (Nx4, x1 y1 x2 y2) with every box of ``b`` (Mx4)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _match(iou: np.ndarray, min_iou: float) -> tuple[list[tuple[int, int]], set[int], set[int]]:
    """Optimal pairs (row, col) of an IoU matrix with IoU >= min_iou; unmatched rows and cols."""
    rows, cols = set(range(iou.shape[0])), set(range(iou.shape[1]))
    if not rows or not cols:
        return [], rows, cols
    cost = np.where(iou >= min_iou, 1.0 - iou, 2.0)  # 2: a pair that is never accepted
    pairs = [(int(r), int(c)) for r, c in zip(*linear_assignment(cost)) if iou[r, c] >= min_iou]
    return pairs, rows - {r for r, _ in pairs}, cols - {c for _, c in pairs}


# ----------------------------------------------------------------------------- Kalman filter
_F = np.eye(8)
_F[:4, 4:] = np.eye(4)  # x' = x + v (one frame)
_H = np.eye(4, 8)
_STD_POS, _STD_VEL = 1.0 / 20.0, 1.0 / 160.0  # SORT / ByteTrack's weights, times the box height


def _xywh(box: Sequence[float]) -> np.ndarray:
    x1, y1, x2, y2 = (float(v) for v in box)
    return np.array([(x1 + x2) / 2.0, (y1 + y2) / 2.0, x2 - x1, y2 - y1])


def _box(state: np.ndarray, grow: float = 1.0) -> np.ndarray:
    cx, cy, w, h = state[:4]
    w, h = max(w, 1e-3) * grow, max(h, 1e-3) * grow
    return np.array([cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0])


@dataclass(eq=False)
class Track:
    """One tracked object: its Kalman state (cx, cy, w, h and their per-frame velocities)."""

    mean: np.ndarray
    cov: np.ndarray
    state: str = TENTATIVE
    track_id: int | None = None
    hits: int = 1
    lost_frames: int = 0
    label: str = "object"
    score: float = 1.0
    feature: np.ndarray | None = None  # appearance descriptor (with image=)

    @classmethod
    def start(cls, det: Detection, score: float) -> Track:
        z = _xywh(det.box)
        h = max(z[3], 1.0)
        std = np.array([2 * _STD_POS * h] * 4 + [10 * _STD_VEL * h] * 4)
        return cls(np.r_[z, np.zeros(4)], np.diag(std**2), label=det.label, score=score)

    def predict(self, damping: float = 1.0) -> None:
        if damping != 1.0:
            self.mean[4:] *= damping
        h = max(self.mean[3], 1.0)
        q = np.diag(np.array([_STD_POS * h] * 4 + [_STD_VEL * h] * 4) ** 2)
        self.mean = _F @ self.mean
        self.cov = _F @ self.cov @ _F.T + q

    def correct(self, det: Detection, score: float) -> None:
        z = _xywh(det.box)
        h = max(self.mean[3], 1.0)
        r = np.diag(np.full(4, (_STD_POS * h) ** 2))
        s = _H @ self.cov @ _H.T + r
        gain = np.linalg.solve(s, _H @ self.cov).T
        self.mean = self.mean + gain @ (z - _H @ self.mean)
        self.cov = self.cov - gain @ s @ gain.T
        self.hits += 1
        self.lost_frames = 0
        self.label, self.score = det.label, score

    def shift_x(self, fn) -> None:
        """Move the predicted box by the column mapping ``fn`` (camera rotation)."""
        x1, _, x2, _ = _box(self.mean)
        n1, n2 = fn(x1), fn(x2)
        self.mean[0] = (n1 + n2) / 2.0
        self.mean[2] = max(n2 - n1, 1e-3)

    def box(self, grow: float = 1.0) -> np.ndarray:
        return _box(self.mean, grow)

    def remember(self, feature: np.ndarray | None, weight: float) -> None:
        if feature is None:
            return
        self.feature = feature if self.feature is None else (1 - weight) * self.feature + weight * feature


DARK_SUM = 24.0  # R + G + B below which (8-bit) a pixel's chromaticity is left out


def appearance(image: np.ndarray, box: Sequence[float], bins: int = 8) -> np.ndarray | None:
    """The colour descriptor of a box (module docstring): a normalised ``bins`` x ``bins``
    chromaticity histogram of its torso region's lit pixels; None when the region has no pixel in
    the image or under a tenth of it is brighter than ``DARK_SUM``."""
    h, w = image.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    bw, bh = x2 - x1, y2 - y1
    c0, c1 = int(max(0, x1 + 0.25 * bw)), int(min(w, math.ceil(x2 - 0.25 * bw)))
    r0, r1 = int(max(0, y1 + 0.2 * bh)), int(min(h, math.ceil(y1 + 0.55 * bh)))
    if c1 <= c0 or r1 <= r0:
        return None
    patch = image[r0:r1, c0:c1, :3].reshape(-1, 3).astype(np.float64)
    total = patch.sum(1)
    # a pixel darker than DARK_SUM has no chromaticity to speak of (noise over black: r = g = 0);
    # a box of (nearly) only such pixels has no colour descriptor rather than a "black" one
    lit = total >= DARK_SUM
    if lit.sum() < max(1, 0.1 * len(total)):
        return None
    patch, total = patch[lit], total[lit]
    a = np.minimum((patch[:, 0] / total * bins).astype(np.intp), bins - 1)
    b = np.minimum((patch[:, 1] / total * bins).astype(np.intp), bins - 1)
    hist = np.bincount(a * bins + b, minlength=bins * bins).astype(np.float64)
    return hist / hist.sum()


def bhattacharyya(p: np.ndarray, q: np.ndarray) -> float:
    """Bhattacharyya distance sqrt(1 - sum sqrt(p q)) of two normalised histograms, in [0, 1]."""
    return math.sqrt(max(0.0, 1.0 - float(np.sum(np.sqrt(p * q)))))


def rotation_shift(yaw_change: float, focal: float, cx: float):
    """The column mapping u -> u' of a camera turning ``yaw_change`` rad counter-clockwise (to the
    left) about its vertical axis, principal column ``cx``, focal ``focal`` px: a point at bearing
    atan((cx - u) / f) left of the axis is at that bearing minus the turn afterwards."""

    def fn(u: float) -> float:
        a = math.atan2(cx - u, focal) - yaw_change
        a = max(min(a, 1.55), -1.55)  # behind the camera: pinned far outside the frame
        return cx - focal * math.tan(a)

    return fn


@dataclass
class ByteTracker:
    """The tracker; call `update` once per frame with that frame's detections."""

    config: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self.next_id = 1
        self.frame = 0

    def active_ids(self) -> set[int]:
        """Ids of the confirmed tracks still kept (tracked now or lost for at most track_buffer frames)."""
        return {t.track_id for t in self.tracks if t.track_id is not None}

    def update(
        self,
        detections: Sequence[Detection],
        *,
        camera_yaw_change: float | None = None,
        focal: float | None = None,
        cx: float | None = None,
        image: np.ndarray | None = None,
    ) -> list[Detection]:
        """The frame's detections with ``track_id`` set (same order; module docstring). With the
        drone's yaw change since the last frame (rad), its focal and principal column (px), the
        predictions are first moved by the camera's rotation; with the frame's ``image`` lost
        tracks are matched by appearance too."""
        cfg = self.config
        self.frame += 1
        out = [replace(d, track_id=None) for d in detections]
        scores = [
            1.0 if d.score is None or not math.isfinite(d.score) else float(d.score) for d in detections
        ]
        for t in self.tracks:
            t.predict(cfg.lost_damping if t.state == LOST else 1.0)
        if camera_yaw_change and focal and cx is not None:
            fn = rotation_shift(float(camera_yaw_change), float(focal), float(cx))
            for t in self.tracks:
                t.shift_x(fn)

        boxes = np.array([d.box for d in detections], dtype=np.float64).reshape(-1, 4)
        high = [i for i, s in enumerate(scores) if s >= cfg.high_score]
        low = [i for i, s in enumerate(scores) if cfg.low_score <= s < cfg.high_score]
        confirmed = [t for t in self.tracks if t.state in (TRACKED, LOST)]
        tentative = [t for t in self.tracks if t.state == TENTATIVE]

        def grow(t: Track) -> float:
            return min(2.0, 1.0 + cfg.lost_grow * t.lost_frames)

        features: dict[int, np.ndarray | None] = {}
        if image is not None:
            features = {i: appearance(image, d.box) for i, d in enumerate(detections)}

        def gated(tracks: list[Track], cols: list[int], grown: bool = False) -> np.ndarray:
            rows = np.array([t.box(grow(t) if grown else 1.0) for t in tracks]).reshape(-1, 4)
            iou = iou_matrix(rows, boxes[cols])
            if iou.size:
                th = np.maximum(rows[:, 3] - rows[:, 1], 1e-3)[:, None]
                dh = np.maximum(boxes[cols, 3] - boxes[cols, 1], 1e-3)[None, :]
                grown_h = np.array([grow(t) if grown else 1.0 for t in tracks])[:, None]
                ratio = np.maximum(th / grown_h / dh, dh * grown_h / th)
                iou[ratio > cfg.max_scale_change] = 0.0
            for r, t in enumerate(tracks):
                for k, i in enumerate(cols):
                    f = features.get(i)
                    if iou[r, k] > 0 and t.feature is not None and f is not None:
                        if bhattacharyya(t.feature, f) > cfg.appearance_gate:
                            iou[r, k] = 0.0
            return iou

        # 1. high-score boxes against confirmed tracks (tracked and lost)
        pairs, left_tracks, left_high = _match(gated(confirmed, high, grown=True), cfg.match_iou)
        matched: dict[int, Track] = {}
        for r, c in pairs:
            matched[high[c]] = confirmed[r]
        if image is not None:
            lost = [confirmed[r] for r in sorted(left_tracks) if confirmed[r].state == LOST]
            lost = [t for t in lost if t.feature is not None]
            cols = [c for c in sorted(left_high) if features[high[c]] is not None]
            if lost and cols:
                dist = np.array([[bhattacharyya(t.feature, features[high[c]]) for c in cols] for t in lost])
                for r, k in zip(*linear_assignment(dist)):
                    if dist[r, k] <= cfg.appearance_max:
                        matched[high[cols[k]]] = lost[r]
                        left_tracks.discard(confirmed.index(lost[r]))
                        left_high.discard(cols[k])
        # 2. low-score boxes against the tracks tracked in the last frame and unmatched so far
        rest = [confirmed[r] for r in sorted(left_tracks) if confirmed[r].state == TRACKED]
        pairs, _, _ = _match(gated(rest, low), cfg.low_match_iou)
        for r, c in pairs:
            matched[low[c]] = rest[r]
        # 3. tentative tracks against the high-score boxes left
        high_left = [high[c] for c in sorted(left_high)]
        iou = iou_matrix(np.array([t.box() for t in tentative]).reshape(-1, 4), boxes[high_left])
        pairs, _, left_new = _match(iou, cfg.tentative_iou)
        for r, c in pairs:
            matched[high_left[c]] = tentative[r]

        seen = set()
        for i, t in matched.items():
            if t.state == LOST and iou_matrix(t.box(), boxes[i])[0, 0] == 0.0:
                t.mean[:4], t.mean[4:] = _xywh(detections[i].box), 0.0  # re-found elsewhere: restart there
            t.correct(detections[i], scores[i])
            t.remember(features.get(i), cfg.appearance_ema)
            seen.add(id(t))
            if t.state == TENTATIVE and t.hits >= cfg.min_hits:
                t.track_id, self.next_id = self.next_id, self.next_id + 1
            if t.track_id is not None:
                t.state = TRACKED
                out[i].track_id = t.track_id
        kept = []
        for t in self.tracks:
            if id(t) not in seen:
                if t.state == TENTATIVE:
                    continue  # seen once: dropped
                t.state = LOST
                t.lost_frames += 1
                if t.lost_frames > cfg.track_buffer:
                    continue
            kept.append(t)
        # 4. new tentative tracks (confirmed at once when min_hits is 1)
        for c in sorted(left_new):
            i = high_left[c]
            if scores[i] < cfg.new_score:
                continue
            t = Track.start(detections[i], scores[i])
            t.remember(features.get(i), 1.0)
            if cfg.min_hits <= 1 or self.frame == 1:  # the first frame's boxes are confirmed at once
                t.track_id, self.next_id, t.state = self.next_id, self.next_id + 1, TRACKED
                out[i].track_id = t.track_id
            kept.append(t)
        self.tracks = self._without_duplicates(kept, out)
        return out

    def _without_duplicates(self, tracks: list[Track], out: list[Detection]) -> list[Track]:
        """Drop the younger of a tracked / lost pair overlapping by IoU >= duplicate_iou (its id
        leaves the frame's boxes too)."""
        tracked = [t for t in tracks if t.state == TRACKED]
        lost = [t for t in tracks if t.state == LOST]
        if not tracked or not lost:
            return tracks
        iou = iou_matrix(np.array([t.box() for t in tracked]), np.array([t.box() for t in lost]))
        drop = set()
        for r, c in zip(*np.nonzero(iou >= self.config.duplicate_iou)):
            a, b = tracked[r], lost[c]
            drop.add(id(a) if a.track_id > b.track_id else id(b))  # ids grow with age
        gone = {t.track_id for t in tracks if id(t) in drop}
        for d in out:
            if d.track_id in gone:
                d.track_id = None
        return [t for t in tracks if id(t) not in drop]


__all__ = [
    "ByteTracker",
    "Track",
    "TrackerConfig",
    "appearance",
    "assign",
    "bhattacharyya",
    "iou_matrix",
    "linear_assignment",
    "rotation_shift",
]
