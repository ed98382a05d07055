"""The simulator's live view and flight record (``view=HOST:PORT``, ``record=FILE.mcap``).

`open_observers` opens both before the run (a port in use, an unwritable path: an error
before the first step) and adds them to `Simulation.observers`; `close_observers` finishes the
record with the run's summary and stops the server. Both need the ``[view]`` extra.
"""

from __future__ import annotations

from typing import Any


class _SimView:
    """Publishes each step into a `depthnet.view.server.LiveView`."""

    def __init__(self, view: Any) -> None:
        self.view = view

    def observe(self, sim: Any, rec: dict[str, Any], step: dict[str, Any]) -> None:
        people = [(p["x"], p["y"]) for p in step["meta"]["people"]]
        self.view.publish(
            step["t"],
            image=step["frame"],
            depth=step["depth"],
            measurements=step["measurements"],
            target=step["target"],
            command=step["command"].to_json(),
            pose=step["pose"],
            people=people,
            safety=step.get("safety"),
        )


def open_observers(sim: Any, *, record: str | None = None, view: str | None = None, echo=print) -> list:
    """The record and view observers of ``sim`` (added to it), opened now."""
    out: list = []
    if view:
        from depthnet.view.server import LiveView, parse_view

        host, port = parse_view(view, "view")
        live = LiveView(host, port, where="view")
        out.append(_SimView(live))
        echo(f"[simulate] live view on {live.address} (Foxglove: open connection, docs/flying.md)")
    if record:
        from depthnet.record.sim import SimRecorder, run_settings
        from depthnet.record.writer import open_record

        try:
            recorder = open_record(
                record, run_settings(sim.cfg, getattr(sim.depth, "correction", None)), "record"
            )
        except Exception:
            close_observers(out, None)
            raise
        out.append(SimRecorder(recorder, run_settings(sim.cfg, getattr(sim.depth, "correction", None))))
        echo(f"[simulate] recording to {record}")
    sim.observers.extend(out)
    return out


def close_observers(observers: list, summary: dict[str, Any] | None) -> None:
    """Finish the record (with ``summary``) and stop the view."""
    for o in observers:
        if hasattr(o, "recorder"):
            o.recorder.close(summary)
        elif hasattr(o, "view"):
            o.view.close()


__all__ = ["close_observers", "open_observers"]
