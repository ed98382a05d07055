"""``depthnet replay FILE.mcap [--out DIR] [key=value ...]``: the follow core re-run on a record.

From each recorded step's depth map, detections (their recorded track ids dropped), camera
frame, pose and capture time, the replay runs the tracker (`depthnet.follow.tracker`), the
read-out (`depthnet.follow.measure.measure_boxes`) and the controller
(`depthnet.follow.controller`) again, with the settings the record was made with
(``depthnet.run`` metadata) or others (``key=value`` overrides: ``controller.k_p=0.5``,
``controller.target=largest``, ``camera.readout=d_median``, ``tracker.track_buffer=10``,
``tracker=null`` for no tracker), and compares every command with the recorded one. It is open
loop: the recorded poses and capture times are used as they were, whatever the new commands
would have made the drone do. A record of the ground station (``kind: ground-station``) carries
each frame's camera (focal, principal column, pitch) in its ``/target`` message; those values
are used for that frame (a ``camera.*`` override still wins). A safety supervisor, when a record carries its settings
(``safety``), is not re-run here: its recorded reports stay in the record.

``DIR/summary.json`` (DIR default: FILE's stem next to it): ``commands_equal`` (every command's
mode, psi_c, x_c, y_c equal to the recorded one within 1e-6 rad / 1e-6 m), ``commands_max_diff``
(the largest difference, m or rad), ``command_mismatches`` (steps), the replay's own run summary
(``time_to_acquire_s``, ``mode_switches``, ``lost_episodes``, ``tracking_fraction``,
``identity_switches`` by track id, ``target_track_ids``, ``final_mode``, ``steps``,
``duration_s``) and the recorded summary (``recorded``). Also ``DIR/commands.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import yaml

from depthnet.follow.controller import SEARCH, TRACK, ControllerConfig, TrackingController
from depthnet.follow.measure import measure_boxes
from depthnet.follow.tracker import ByteTracker, TrackerConfig
from depthnet.follow.types import Detection
from depthnet.record.reader import Record, read_record
from depthnet.record.writer import RecordError

TOL = 1e-6
SECTIONS = ("controller", "tracker", "camera")


class _Correction:
    def __init__(self, c_o: float, c_s: float) -> None:
        self.c_o, self.c_s = float(c_o), float(c_s)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``section.key=value`` (value as YAML) into {section: {key: value}}; ``tracker=null``."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key:
            raise ValueError(f"override {item!r}: expected key=value")
        value = yaml.safe_load(text) if text else None
        section, _, name = key.partition(".")
        if section not in SECTIONS:
            raise ValueError(f"override {item!r}: the key must start with one of {', '.join(SECTIONS)}")
        if not name:
            if section != "tracker" or value is not None:
                raise ValueError(f"override {item!r}: only tracker=null stands alone")
            out["tracker"] = None
            continue
        sec = out.setdefault(section, {})
        if sec is None:
            raise ValueError(f"override {item!r}: tracker=null was given too")
        sec[name] = value
    return out


def _settings(run: dict[str, Any], overrides: dict[str, Any]):
    ctl = dict(run.get("controller") or {})
    ctl.update(overrides.get("controller") or {})
    if isinstance(ctl.get("offset"), list):
        ctl["offset"] = tuple(ctl["offset"])
    known = {f.name for f in fields(ControllerConfig)}
    bad = sorted(set(ctl) - known)
    if bad:
        raise ValueError(f"controller: unknown key(s) {bad}; known: {sorted(known)}")
    trk = run.get("tracker")
    if "tracker" in overrides and overrides["tracker"] is None:
        trk = None
    elif overrides.get("tracker"):
        trk = {**(trk or {}), **overrides["tracker"]}
    if trk is not None:
        known = {f.name for f in fields(TrackerConfig)}
        bad = sorted(set(trk) - known)
        if bad:
            raise ValueError(f"tracker: unknown key(s) {bad}; known: {sorted(known)}")
    cam = {**(run.get("camera") or {}), **(overrides.get("camera") or {})}
    return ControllerConfig(**ctl), (TrackerConfig(**trk) if trk is not None else None), cam


def replay(record: Record, overrides: dict[str, Any] | None = None) -> tuple[dict[str, Any], list[dict]]:
    """(summary, commands) of the follow core re-run on ``record`` (module docstring)."""
    ctl_cfg, trk_cfg, cam = _settings(record.run, overrides or {})
    controller = TrackingController(ctl_cfg)
    tracker = ByteTracker(trk_cfg) if trk_cfg is not None else None
    corr = cam.get("correction")
    correction = _Correction(*corr) if corr else None
    labels = set(record.run["track_labels"]) if record.run.get("track_labels") else None
    body = ctl_cfg.frame == "body"
    commands, diffs, mismatches, last_yaw = [], [], 0, None
    given = (overrides or {}).get("camera") or {}
    base = cam
    for s in record.steps:
        if s.depth is None:
            continue
        cam = {**base, **((s.target or {}).get("camera") or {}), **given}
        dets = [Detection(tuple(box), label, score) for box, label, score, _ in s.detections]
        yaw = None if s.pose is None else s.pose[3]
        if tracker is not None:
            change = None
            if cam.get("compensate_yaw") and yaw is not None and last_yaw is not None:
                change = math.remainder(yaw - last_yaw, 2 * math.pi)
            dets = tracker.update(
                dets, camera_yaw_change=change, focal=cam["focal"], cx=cam.get("cx"), image=s.image
            )
        last_yaw = yaw
        meas = measure_boxes(
            s.depth,
            dets,
            focal=cam["focal"],
            readout=cam.get("readout", "17pt"),
            pitch_down_deg=cam.get("pitch_down_deg", 0.0),
            mount_offset_deg=cam.get("mount_offset_deg", 0.0),
            correction=correction,
        )
        cands = [
            mm for mm in meas if mm.bearing is not None and (labels is None or mm.detection.label in labels)
        ]
        t = s.command.get("t", s.t_ns / 1e9)
        pose = None if body or s.pose is None else (s.pose[0], s.pose[1], s.pose[3])
        doc = controller.step(t, pose, cands).to_json()
        commands.append(doc)
        if s.command:
            d = _diff(doc, s.command)
            diffs.append(d)
            mismatches += d > TOL
    summary = _summary(commands)
    summary.update(
        commands_equal=bool(diffs) and mismatches == 0 and len(diffs) == len(commands),
        commands_max_diff=max(diffs) if diffs else None,
        command_mismatches=mismatches,
        commands_compared=len(diffs),
        settings={
            "controller": asdict(ctl_cfg),
            "tracker": asdict(trk_cfg) if trk_cfg else None,
            "camera": base,
        },
        record=str(record.path),
        recorded=record.summary,
    )
    return summary, commands


def _diff(a: dict[str, Any], b: dict[str, Any]) -> float:
    """The largest difference of psi_c, x_c, y_c (inf when the modes or nullness differ)."""
    if a.get("mode") != b.get("mode") or a.get("hold") != b.get("hold"):
        return math.inf
    worst = 0.0
    for k in ("psi_c", "x_c", "y_c"):
        va, vb = a.get(k), b.get(k)
        if (va is None) != (vb is None):
            return math.inf
        if va is not None:
            d = abs(math.remainder(va - vb, 2 * math.pi)) if k == "psi_c" else abs(va - vb)
            worst = max(worst, d)
    return worst


def _summary(commands: list[dict[str, Any]]) -> dict[str, Any]:
    if not commands:
        return {"steps": 0}
    acquire = next((c["t"] for c in commands if c["switched"] and c["mode"] == TRACK), None)
    ids, switches, last = [], 0, None
    for c in commands:
        tid = c.get("track_id") if c["mode"] == TRACK and c.get("target") is not None else None
        if c["mode"] != TRACK:
            last = None
        elif tid is not None:
            switches += last is not None and tid != last
            last = tid
            if tid not in ids:
                ids.append(tid)
    return {
        "time_to_acquire_s": None if acquire is None else round(acquire - commands[0]["t"], 4),
        "mode_switches": sum(bool(c["switched"]) for c in commands),
        "lost_episodes": sum(bool(c["switched"]) and c["mode"] == SEARCH for c in commands),
        "tracking_fraction": round(sum(c["mode"] == TRACK for c in commands) / len(commands), 4),
        "identity_switches": switches,
        "target_track_ids": ids,
        "final_mode": commands[-1]["mode"],
        "steps": len(commands),
        "duration_s": round(commands[-1]["t"] - commands[0]["t"], 4),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="depthnet replay", description=__doc__.split("\n\n")[0])
    p.add_argument("record", help="a flight record (.mcap) written with --record / record=")
    p.add_argument("--out", help="output folder (default: the record's stem next to it)")
    p.add_argument("overrides", nargs="*", help="controller.KEY=V, tracker.KEY=V, tracker=null, camera.KEY=V")
    args = p.parse_intermixed_args(argv)
    try:
        overrides = parse_overrides(args.overrides)
        record = read_record(args.record)
        summary, commands = replay(record, overrides)
    except (RecordError, ValueError, TypeError) as e:
        print(f"depthnet replay: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.record).with_suffix("")
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    with open(out / "commands.jsonl", "w") as f:
        for c in commands:
            f.write(json.dumps(c) + "\n")
    keys = ("steps", "commands_equal", "commands_max_diff", "mode_switches", "identity_switches")
    print(json.dumps({k: summary.get(k) for k in keys}))
    print(f"summary: {out / 'summary.json'}")
    return 0


__all__ = ["main", "parse_overrides", "replay"]
