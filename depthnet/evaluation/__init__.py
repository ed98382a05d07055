"""Evaluation on any data config with the NYU protocol (`EvalProtocol`: the Eigen crop, valid
ground truth 1e-3 < gt < 10 m, the prediction clipped to that range after non-finite values are
replaced, per-image metrics averaged, as the evaluation code of Lee et al., BTS, 2019, Kim et al.,
GLPDepth, 2022, and Bhat et al., AdaBins, CVPR 2021). Every result records the protocol that
produced it, with the ground truth named as the published rows name it (`protocol_dataset`).

Outputs in the run directory (one sub-folder per checkpoint when several are given):
``evaluate.log`` (what the console shows, `depthnet.logs`), ``results.json``, ``per_image.csv``,
``predictions/<name>.png`` (uint16 mm, with ``save_predictions``), ``sensitivity.{md,csv,json}``
(the perturbation scenarios of Machkour et al., IJCIS 2023: metrics, and with ``eval.targets``
the distance RMSE / ARE of each read-out), ``static_targets.md`` (ARE / CV per target label or
0.25 m bin, plus "all", as in Pan et al., MoNA Bench, Drones 2024) and ``distance_pairs.csv``
(uncorrected estimates vs truth, for `depthnet.calibration`); ``table.{md,csv,tex}`` (+
``table_notes.txt``), with the published NYU rows when a run was scored on NYU (or as
``eval.include_published`` says). With ``eval.figures`` (matplotlib, `depthnet.plots`), each as
PNG and PDF: ``figures/qualitative``, ``figures/error_vs_distance`` (+ ``.json``),
``figures/sensitivity`` (with ``eval.sensitivity``) and ``figures/static_targets`` (with
``eval.targets``).

Modules: `protocol` (`EvalProtocol`, `protocol_dataset`), `loop` (`run_inference`), `targets`
(static targets and distance errors), `sensitivity` (perturbation scenarios); this module runs
them per checkpoint (`evaluate_checkpoint`) and for ``evaluate.py`` (`evaluate`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torch.utils.data import Dataset

from depthnet import plots, tables
from depthnet.data import build_dataset
from depthnet.distance import static_target_table
from depthnet.evaluation.loop import run_inference, select_indices, write_per_image_csv
from depthnet.evaluation.protocol import EvalProtocol, protocol_dataset
from depthnet.evaluation.sensitivity import PerturbedDataset, run_sensitivity, scenario_table
from depthnet.evaluation.targets import (
    distance_errors,
    load_targets,
    synthetic_targets,
    target_records_for,
    write_distance_pairs,
)
from depthnet.logs import FILE_ONLY, logging_to
from depthnet.metrics import METRIC_KEYS, format_metrics
from depthnet.models import count_parameters
from depthnet.models.pretrained import from_pretrained

log = logging.getLogger(__name__)

__all__ = [
    "EvalProtocol",
    "PerturbedDataset",
    "distance_errors",
    "evaluate",
    "evaluate_checkpoint",
    "load_targets",
    "protocol_dataset",
    "run_inference",
    "run_sensitivity",
    "scenario_table",
    "synthetic_targets",
    "target_records_for",
]


def evaluate_checkpoint(
    ckpt_path: str,
    dataset: Dataset,
    protocol: EvalProtocol,
    ev: Mapping[str, Any],
    out_dir: Path,
    targets=None,
) -> dict[str, Any]:
    """Evaluate one checkpoint under `protocol`; `ev` (the ``eval`` config) chooses the outputs:
    results, CSV, figures, static targets and (optionally) the sensitivity table."""
    model = from_pretrained(ckpt_path, map_location=protocol.device)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_indices = (
        select_indices(len(dataset), int(ev["num_figure_images"]), int(ev["seed"]), ev.get("figure_indices"))
        if ev["figures"]
        else set()
    )
    out = run_inference(
        model,
        dataset,
        protocol,
        out_dir=out_dir,
        save_predictions=bool(ev["save_predictions"]),
        figure_indices=figure_indices,
        error_stride=int(ev["error_stride"]) if ev["figures"] else 0,
        targets=targets,
        desc=f"eval {model.config.name}",
    )
    metrics = out["metrics"]
    result = {
        "name": ev.get("name") or model.config.name,
        "model": model.config.name,
        "params": count_parameters(model),
        "metrics": {k: metrics[k] for k in METRIC_KEYS},
        "protocol": protocol.record(metrics, str(ckpt_path)),
        "model_config": model.config.to_dict(),
    }
    log.info(
        "%s (%s) on %s, %d images: %s",
        ckpt_path,
        model.config.name,
        protocol.dataset,
        metrics["num_images"],
        format_metrics(metrics, ("abs_rel", "rmse", "d1")),
    )
    write_per_image_csv(out_dir / "per_image.csv", out["per_image"])
    figures, dpi = out_dir / "figures", int(ev.get("figure_dpi") or plots.DPI)
    if ev["figures"] and out["figure_samples"]:
        plots.qualitative_figure(out["figure_samples"], protocol.max_depth, figures / "qualitative", dpi=dpi)
        binned = plots.error_vs_distance(
            *out["error_samples"],
            bins=int(ev["error_bins"]),
            out_path=figures / "error_vs_distance",
            min_depth=protocol.min_depth,
            max_depth=protocol.max_depth,
            dpi=dpi,
        )
        (figures / "error_vs_distance.json").write_text(json.dumps(binned, indent=2))
    if out["target_records"]:
        rows, md = static_target_table(out["target_records"])
        result["static_targets"] = rows
        result["distance_errors"] = distance_errors(out["target_records"])
        (out_dir / "static_targets.md").write_text(md)
        if ev["figures"]:
            plots.static_targets_figure(rows, figures / "static_targets", dpi=dpi)
        write_distance_pairs(out_dir / "distance_pairs.csv", out["target_records"])  # raw read-outs
    if ev["sensitivity"]:
        result["sensitivity"] = run_sensitivity(
            model,
            dataset,
            protocol,
            out_dir,
            metrics,
            scenarios=ev["sensitivity_scenarios"],
            params=ev.get("sensitivity_params"),
            targets=targets,
            normal_records=out["target_records"] if targets else None,
        )
        if ev["figures"]:
            plots.sensitivity_figure(result["sensitivity"], figures / "sensitivity", dpi=dpi)
    (out_dir / "results.json").write_text(json.dumps(result, indent=2))
    return result


def evaluate(cfg) -> list[dict[str, Any]]:
    """Entry point behind ``evaluate.py``: every checkpoint of ``cfg.ckpt_path`` on ``cfg.data``;
    the console lines also go to ``evaluate.log`` in the output folder."""
    from omegaconf import OmegaConf  # hydra's config library, needed only by the entry point

    ev = OmegaConf.to_container(cfg.eval, resolve=True)
    out_root = Path(cfg.paths.output_dir if ev.get("out_dir") is None else ev["out_dir"])
    with logging_to(out_root / "evaluate.log"):
        try:
            return _evaluate(cfg, ev, out_root)
        except Exception as e:  # the console shows the traceback; the log keeps the error too
            log.error("evaluation failed: %s: %s", type(e).__name__, e, extra=FILE_ONLY)
            raise


def _evaluate(cfg, ev: dict[str, Any], out_root: Path) -> list[dict[str, Any]]:
    if ev["figures"]:
        try:
            plots.require_matplotlib()  # before the inference, not after it
        except plots.PlotsUnavailableError as e:
            raise plots.PlotsUnavailableError(f"eval.figures=true: {e}; or set eval.figures=false") from e
    ckpts = cfg.ckpt_path
    ckpts = [ckpts] if isinstance(ckpts, str) else list(ckpts)
    if not ckpts:
        raise ValueError("ckpt_path: give at least one checkpoint")
    for c in ckpts:
        if not Path(c).is_file():
            raise FileNotFoundError(f"ckpt_path: checkpoint not found: {c}")
    protocol = EvalProtocol.from_config(ev, cfg.data)
    dataset = build_dataset(cfg.data, protocol.split)
    targets = None
    if ev.get("targets") == "synthetic":
        targets = synthetic_targets(dataset)
    elif ev.get("targets"):
        targets = load_targets(ev["targets"])
    results = []
    for i, ckpt in enumerate(ckpts):
        out_dir = (
            out_root
            if len(ckpts) == 1
            else out_root / f"{i:02d}_{Path(ckpt).parent.parent.name or Path(ckpt).stem}"
        )
        results.append(evaluate_checkpoint(ckpt, dataset, protocol, ev, out_dir, targets))
    table = tables.write_tables(results, out_root, include_published=ev.get("include_published", "auto"))
    log.info("%s", tables.to_markdown(table))
    log.info(
        "results: %s  table: %s  log: %s",
        out_root / "results.json" if len(ckpts) == 1 else out_root,
        out_root / "table.md",
        out_root / "evaluate.log",
    )
    return results
