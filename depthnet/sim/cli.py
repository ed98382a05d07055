"""``depthnet simulate``: the closed-loop simulation as a hydra task (configs/simulate.yaml).

    depthnet simulate [sim=paper|walking|disturbance|push|drops|lost] [depth=oracle]
                      [depth=model model_path=RUN/model.onnx] [detector=yolo.onnx] [key=value ...]

`main(cfg)` takes the composed config (the `sim` group is the scenario; the top-level keys pick
the depth source, the detector, the read-out, the controller, the timing and the seed) and
writes into the hydra run dir (or ``out_dir``):

- ``trace.jsonl``: one JSON object per control step (`depthnet.sim.loop.Simulation.step`);
- ``summary.json``: `depthnet.sim.metrics.summarize` plus what ran (scenario, depth, detector,
  seed, timing) and the figure paths;
- ``figures/{trajectory,distance,bearing,modes}.{png,pdf}`` with matplotlib (`figures=true`).

Returns the summary. Importing this module needs neither hydra nor torch; a checkpoint
(``model_path=*.pt``) imports torch when it is loaded.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from depthnet.calibration import LinearCorrection
from depthnet.record.session import sigterm_as_interrupt
from depthnet.sim.figures import write_figures
from depthnet.sim.loop import ModelDepth, OracleDepth, SimConfig, Simulation
from depthnet.sim.metrics import settle_distance, summarize
from depthnet.sim.observe import close_observers, open_observers
from depthnet.sim.people import with_boxes

DEPTH_SOURCES = ("oracle", "model")


def _plain(node: Any) -> Any:
    """A hydra / OmegaConf node as plain Python containers (anything else unchanged)."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf
    except ImportError:
        return node
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def sim_config(cfg: Any) -> SimConfig:
    """The `SimConfig` of a composed simulate config: the ``sim`` node plus the top-level
    ``seed``, ``timing``, ``readout``, ``controller`` and ``safety`` (the `control` config group;
    null keys: the dataclasses' defaults). A bad controller or safety value raises
    `ControlConfigError` naming its key."""
    controller = {k: v for k, v in (_plain(cfg.controller) or {}).items() if v is not None}
    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int):
        raise ValueError(f"seed must be an integer, got {cfg.seed!r}")
    safety = {k: v for k, v in (_plain(cfg.get("safety")) or {}).items() if v is not None}
    if cfg.get("target") is not None:
        controller.setdefault("target", str(cfg.target))
    sim = SimConfig.from_dict(
        _plain(cfg.sim),
        seed=int(cfg.seed),
        timing=str(cfg.timing),
        readout=str(cfg.readout),
        controller=controller,
        safety=safety,
    )
    return with_boxes(sim, cfg.get("boxes", True))


def depth_source(cfg: Any):
    """`OracleDepth` for ``depth=oracle``; for ``depth=model`` the deployed ``model_path`` (checkpoint
    or ONNX) with the optional ``calibration`` YAML, as `ModelDepth`."""
    if cfg.depth not in DEPTH_SOURCES:
        raise ValueError(f"depth must be one of {DEPTH_SOURCES}, got {cfg.depth!r}")
    if cfg.depth == "oracle":
        return OracleDepth()
    if not cfg.model_path:
        raise ValueError("depth=model needs model_path=PATH (a depthnet checkpoint .pt or an exported .onnx)")
    from depthnet.runtime.loader import open_model

    model = open_model(
        cfg.model_path,
        device=cfg.provider,
        where="precision",
        threads=cfg.threads,
        precision=cfg.get("precision", "auto"),
        backend=cfg.get("backend", "auto"),
        size=None,  # OpenVINO: compiled for the camera's own frame size, as the ground station does
    )
    if model.choice is not None:
        print(f"[simulate] depth model: {model.choice.line()}")
    correction = LinearCorrection.from_yaml(cfg.calibration) if cfg.calibration else None
    return ModelDepth(model, correction)


def _runtime_choice(depth) -> dict[str, Any] | None:
    """How the depth model's backend and precision were chosen (`depthnet.runtime.auto.Resolved`)."""
    choice = getattr(getattr(depth, "model", None), "choice", None)
    return None if choice is None else choice.to_dict()


def detector_for(cfg: Any):
    """None (the renderer's true box) or a `YoloDetector` for ``detector=PATH``."""
    if not cfg.detector:
        return None
    from depthnet.runtime.detector import YoloDetector

    classes = _plain(cfg.detector_classes)
    conf = cfg.detector_conf
    if isinstance(conf, bool) or not isinstance(conf, (int, float)) or not 0 <= conf <= 1:
        raise ValueError(f"detector_conf must be a number in [0, 1], got {conf!r}")
    return YoloDetector(
        cfg.detector,
        conf=float(cfg.detector_conf),
        classes=None if classes is None else [int(c) for c in classes],
        threads=cfg.threads,
    )


def simulate(
    sim_cfg: SimConfig,
    out_dir: str | Path,
    *,
    depth=None,
    detector=None,
    figures: bool = True,
    echo: Callable[[str], None] = print,
    record: str | None = None,
    view: str | None = None,
) -> dict[str, Any]:
    """Run one scenario and write trace.jsonl, summary.json and the figures into ``out_dir``;
    ``record``: also FILE.mcap (finished after Ctrl-C / SIGTERM too), ``view``: serve HOST:PORT."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sim = Simulation(sim_cfg, depth=depth, detector=detector)
    observers = open_observers(sim, record=record, view=view, echo=echo) if record or view else []
    echo(
        f"[simulate] scenario {sim_cfg.name}: {sim_cfg.duration_s:g} s at {sim_cfg.image_size[0]}x"
        f"{sim_cfg.image_size[1]}, depth {sim.depth.name}, boxes "
        f"{'from ' + str(detector.path) if detector is not None else 'from the renderer'}, timing "
        f"{sim_cfg.timing}, seed {sim_cfg.seed}"
    )
    wall = time.perf_counter()
    trace: list[dict[str, Any]] = []

    def on_step(rec: dict[str, Any]) -> None:
        trace.append(rec)
        f.write(json.dumps(rec) + "\n")

    try:
        with sigterm_as_interrupt(), open(out_dir / "trace.jsonl", "w") as f:
            sim.run(on_step=on_step)
    except KeyboardInterrupt:  # the record is finished with what ran
        partial = summarize(trace, settle_distance(sim_cfg.controller)) if trace else {}
        close_observers(observers, {**partial, "interrupted": True})
        raise
    except BaseException:
        close_observers(observers, {"failed": True, "steps": len(trace)})
        raise
    wall = time.perf_counter() - wall
    summary = summarize(trace, settle_distance(sim_cfg.controller))
    adapter = sim.adapter.stats()
    summary.update(
        interventions=sim.supervisor.counts(),
        setpoints_sent=adapter["setpoints_sent"],
        max_speed_m_s=adapter["max_speed_m_s"],
    )
    summary.update(
        scenario=sim_cfg.name,
        depth=sim.depth.name,
        correction=getattr(sim.depth, "correction_desc", None),
        runtime=_runtime_choice(depth),
        detector=None if detector is None else str(detector.path),
        readout=sim_cfg.readout,
        image_size=list(sim_cfg.image_size),
        timing=sim_cfg.timing,
        seed=sim_cfg.seed,
        wall_s=round(wall, 3),
        trace=str(out_dir / "trace.jsonl"),
    )
    room = {"size": list(sim_cfg.room.size), "furniture": list(sim_cfg.room.furniture)}
    summary["figures"] = write_figures(trace, summary, room, out_dir / "figures") if figures else {}
    if record:
        summary["record"] = str(record)
    close_observers(observers, summary)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _out_dir(cfg: Any) -> Path:
    if cfg.get("out_dir"):
        return Path(cfg.out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ImportError, ValueError):  # composed without a hydra run: the working directory
        return Path.cwd()


def main(cfg: Any) -> dict[str, Any]:
    """The hydra task of ``depthnet simulate`` (module docstring); prints the summary. A bad
    ``controller.*`` / ``safety.*`` value raises `ControlConfigError` naming its key (the error
    boundary prints ``depthnet simulate: error: KEY: ...``, exit 2)."""
    out_dir = _out_dir(cfg)
    sim_cfg = sim_config(cfg)  # a bad value: ControlConfigError / ValueError naming its key
    summary = simulate(
        sim_cfg,
        out_dir,
        depth=depth_source(cfg),
        detector=detector_for(cfg),
        figures=bool(cfg.figures),
        record=cfg.get("record"),
        view=cfg.get("view"),
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "figures"}, indent=2))
    for name, paths in summary["figures"].items():
        print(f"figure {name}: {', '.join(paths)}")
    print(f"summary: {out_dir / 'summary.json'}")
    return summary
