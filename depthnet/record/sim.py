"""The simulator's observer that writes a flight record (`depthnet.sim.loop.Simulation.observers`)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from depthnet.record.writer import FlightRecorder


def run_settings(cfg: Any, correction: Any = None) -> dict[str, Any]:
    """The ``depthnet.run`` metadata of a simulation (the camera's intrinsics come with step 1)."""
    return {
        "kind": "simulate",
        "scenario": cfg.name,
        "seed": cfg.seed,
        "control_period_s": cfg.control_period_s,
        "controller": asdict(cfg.controller),
        "tracker": None if cfg.tracker is None else asdict(cfg.tracker),
        "camera": {
            "pitch_down_deg": cfg.drone.pitch_down_deg,
            "mount_offset_deg": cfg.mount_offset_deg,
            "readout": cfg.readout,
            "correction": None if correction is None else [float(correction.c_o), float(correction.c_s)],
            "compensate_yaw": True,
        },
    }


class SimRecorder:
    """Writes each simulation step into ``recorder`` (`FlightRecorder`)."""

    def __init__(self, recorder: FlightRecorder, settings: dict[str, Any]) -> None:
        self.recorder = recorder
        self.settings = settings
        self.started = False

    def observe(self, sim: Any, rec: dict[str, Any], step: dict[str, Any]) -> None:
        meta, cmd = step["meta"], step["command"]
        if not self.started:
            camera = {**self.settings["camera"], "focal": float(meta["fx"]), "cx": float(meta["cx"])}
            self.recorder.add_run({"camera": camera})
            self.started = True
        target = {
            "track_id": cmd.track_id,
            "index": step["target"],
            "mode": cmd.mode,
            "box": None if cmd.box is None else list(cmd.box),
            "d_xy": cmd.d_xy,
            "psi_r": cmd.psi_r,
            "person": rec.get("target_person"),
        }
        self.recorder.step(
            step["t"],
            image=step["frame"],
            depth=step["depth"],
            detections=step["detections"],
            command=cmd.to_json(),
            pose=step["pose"],
            target=target,
            safety=step.get("safety"),
        )


__all__ = ["SimRecorder", "run_settings"]
