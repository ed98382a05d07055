"""Which person the drone follows: the target policy (``--target`` on the ground station,
``target=`` in ``depthnet simulate``; one parser, `parse_target`).

The policy picks one of a frame's measurements when the controller has no target: at the start,
and again after a lost target's track has expired (`depthnet.follow.controller`); once a track
is acquired the controller follows its id and nothing else.

- ``nearest``: the smallest horizontal distance D_XY (boxes without a distance rank after every
  box with one, then by size);
- ``largest``: the largest box area (the nearest person for people of one size);
- ``center``: the smallest |bearing|, the box closest to the image's centre column;
- ``score``: the highest detector score (boxes without a score rank lowest): the choice of the
  controller without a tracker;
- ``id=N``: the track with id N only (nothing else is ever acquired).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from depthnet.follow.types import Measurement

POLICIES = ("nearest", "largest", "center", "score")


@dataclass(frozen=True)
class TargetPolicy:
    """A parsed target policy: ``kind`` one of `POLICIES` or ``"id"`` with ``track_id``."""

    kind: str = "nearest"
    track_id: int | None = None

    def __str__(self) -> str:
        return f"id={self.track_id}" if self.kind == "id" else self.kind

    def pick(self, measurements: Sequence[Measurement]) -> int | None:
        """Index of the measurement the policy picks (None: empty, or no box of the wanted id)."""
        if not measurements:
            return None
        idx = range(len(measurements))
        if self.kind == "id":
            return next((i for i in idx if measurements[i][0].track_id == self.track_id), None)
        if self.kind == "score":
            return max(idx, key=lambda i: _finite(measurements[i][0].score, -math.inf))
        if self.kind == "center":
            return min(idx, key=lambda i: abs(_finite(measurements[i][2], math.inf)))
        if self.kind == "largest":
            return max(idx, key=lambda i: _area(measurements[i][0].box))
        # nearest: by distance, the boxes without one after, by size
        return min(idx, key=lambda i: (_finite(measurements[i][1], math.inf), -_area(measurements[i][0].box)))


def _finite(v: float | None, default: float) -> float:
    return default if v is None or not math.isfinite(v) else float(v)


def _area(box: Sequence[float]) -> float:
    return max(0.0, float(box[2]) - float(box[0])) * max(0.0, float(box[3]) - float(box[1]))


def parse_target(text: str | TargetPolicy, where: str = "--target") -> TargetPolicy:
    """``nearest``, ``largest``, ``center``, ``score`` or ``id=N`` (N >= 1); ``where`` names the
    flag or config key in the error."""
    if isinstance(text, TargetPolicy):
        return text
    s = str(text).strip().lower()
    if s in POLICIES:
        return TargetPolicy(s)
    if s.startswith("id="):
        n = s[3:].strip()
        if n.isdigit() and int(n) >= 1:
            return TargetPolicy("id", int(n))
    raise ValueError(f"{where}: expected one of {', '.join(POLICIES)} or id=N (N >= 1), got {text!r}")


__all__ = ["POLICIES", "TargetPolicy", "parse_target"]
