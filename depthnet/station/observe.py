"""The ground station's live view and flight record (``--view HOST:PORT``, ``--record FILE.mcap``).

Both are observers of the live loop (`depthnet.station.live.Tracking.observers`): once a frame
they get its step (image, depth, measurements with track ids, command, pose, safety report,
camera) and publish it (`depthnet.view.server.LiveView`) or write it
(`depthnet.record.writer.FlightRecorder`, the simulator's topics and message types). The view is
bound, and the record created, before the first frame: a port in use or an unwritable path is an
error before anything flies. `close_observers` finishes the record with the run's summary
(whatever ended the run: the source's end, Ctrl-C, SIGTERM, an error) and stops the server.

The record's ``depthnet.run`` metadata holds what `depthnet.record.replay` needs to re-run the
step: the controller's, the tracker's and the read-out's settings; the camera of each frame
(focal, principal column, pitch) is in its ``/target`` message, since a source may change it
from frame to frame (the synthetic rooms do). Both need the ``[view]`` extra.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

EXTRA = "pip install 'depthnet[view]'"


class StationView:
    """Publishes each frame's step into a `LiveView`."""

    def __init__(self, view: Any) -> None:
        self.view = view

    def observe(self, step: dict[str, Any]) -> None:
        self.view.publish(
            step["stamp"],
            image=step["image"],
            depth=step["depth"],
            measurements=step["measurements"],
            target=step["target"],
            command=step["command"],
            pose=step["pose"],
            safety=step["safety"],
        )

    def close(self, summary: dict[str, Any] | None = None) -> None:
        self.view.close()


class StationRecorder:
    """Writes each frame's step into a `FlightRecorder`; capture stamps strictly increasing
    (a reader groups a step's messages by their log time)."""

    def __init__(self, recorder: Any) -> None:
        self.recorder = recorder
        self.last_ns = -1

    def observe(self, step: dict[str, Any]) -> None:
        t_ns = max(int(round(step["stamp"] * 1e9)), self.last_ns + 1)
        self.last_ns = t_ns
        cmd = step["command"] or {}
        meas = step["measurements"]
        i = step["target"]
        target = {
            "track_id": cmd.get("track_id"),
            "index": i,
            "mode": cmd.get("mode"),
            "box": cmd.get("box"),
            "d_xy": cmd.get("d_xy"),
            "psi_r": cmd.get("psi_r"),
            "label": meas[i].detection.label if i is not None else None,
            "frame": step["index"],
            "camera": step["camera"],
        }
        self.recorder.step(
            t_ns / 1e9,
            t_ns=t_ns,
            image=step["image"],
            depth=step["depth"],
            detections=[m.detection for m in meas],
            command=step["command"],
            pose=step["pose"],
            target=target,
            safety=step["safety"],
        )

    def close(self, summary: dict[str, Any] | None = None) -> None:
        self.recorder.close(summary)


def run_settings(args: Any, tracking: Any, correction: Any, source: Any, model: Any) -> dict[str, Any]:
    """The ``depthnet.run`` metadata of a ground-station run."""
    controller = getattr(tracking, "controller", None)
    tracker = getattr(tracking, "tracker", None)
    flight = getattr(tracking, "flight", None)
    labels = getattr(tracking, "track_labels", None)
    return {
        "kind": "ground-station",
        "source": source.name,
        "model": f"{model.meta.model_name} {model.meta.precision} ({model.path.name})",
        "drone": None if flight is None else flight.adapter.url,
        "controller": None if controller is None else asdict(controller.config),
        "tracker": None if tracker is None else asdict(tracker.config),
        "track_labels": None if labels is None else sorted(labels),
        "camera": {
            "readout": args.readout,
            "mount_offset_deg": args.mount_offset,
            "pitch_down_deg": args.pitch if args.pitch is not None else 0.0,
            "focal": args.focal,
            "correction": None if correction is None else [float(correction.c_o), float(correction.c_s)],
            "compensate_yaw": flight is not None and flight.frame == "map",
        },
    }


def open_view(spec: str | None, where: str = "--view") -> StationView | None:
    """The live view of ``--view HOST:PORT``, bound now (`ViewError` naming the flag)."""
    if not spec:
        return None
    try:
        from depthnet.view.server import LiveView, parse_view
    except ModuleNotFoundError as e:
        raise ValueError(f"{where} needs the [view] extra ({e.name} is missing): {EXTRA}") from None
    host, port = parse_view(spec, where)
    return StationView(LiveView(host, port, where=where, name="depthnet ground-station"))


def open_recorder(path: str | None, run: dict[str, Any], where: str = "--record") -> StationRecorder | None:
    """The flight record of ``--record FILE.mcap``, created now (`RecordError` naming the flag)."""
    if not path:
        return None
    try:
        from depthnet.record.writer import open_record
    except ModuleNotFoundError as e:
        raise ValueError(f"{where} needs the [view] extra ({e.name} is missing): {EXTRA}") from None
    try:
        return StationRecorder(open_record(path, run, where))
    except ModuleNotFoundError as e:  # mcap_ros2, imported by the writer
        raise ValueError(f"{where} needs the [view] extra ({e.name} is missing): {EXTRA}") from None


def close_observers(observers: list[Any], summary: dict[str, Any] | None) -> None:
    """Finish the record (with ``summary``) and stop the view; each is closed even if another fails."""
    errors = []
    for o in observers:
        try:
            o.close(summary)
        except Exception as e:  # pragma: no cover - reported after the others are closed
            errors.append(e)
    if errors:
        raise errors[0]


__all__ = ["StationRecorder", "StationView", "close_observers", "open_recorder", "open_view", "run_settings"]
