"""What a training run writes besides checkpoints: TensorBoard scalars, image panels and
hparams under ``RUN/tb/``, validation results appended to ``RUN/metrics.json``.

Only rank 0 creates a `RunLogger`; other ranks get ``None`` and skip logging.
"""

from __future__ import annotations

import json
import os
import resource
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthnet.files import write_text_atomic
from depthnet.viz import qualitative_grid


def memory_mib(device: torch.device) -> tuple[str, float]:
    """``("cuda_max_allocated_mib", v)`` on CUDA (peak since the last reset), otherwise
    ``("peak_rss_mib", v)``: the peak resident set size of this process."""
    if device.type == "cuda":
        return "cuda_max_allocated_mib", torch.cuda.max_memory_allocated(device) / 2**20
    return "peak_rss_mib", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def depth_panel(
    images01: torch.Tensor,
    gts: torch.Tensor,
    preds: torch.Tensor,
    *,
    max_depth: float,
    min_depth: float,
    max_error: float,
    cmap: str,
) -> np.ndarray:
    """HxWx3 uint8 RGB panel, one row per sample: input | GT | prediction | |error|, depth on the
    fixed range 0..max_depth and error on 0..max_error; invalid GT pixels are grey."""
    samples = [
        (img, gt, pred)
        for img, gt, pred in zip(images01.float().cpu(), gts.float().cpu(), preds.float().cpu())
    ]
    grid_bgr = qualitative_grid(samples, max_depth, max_error=max_error, cmap=cmap, min_depth=min_depth)
    return np.ascontiguousarray(grid_bgr[..., ::-1])


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}} -> {"a.b": 1}``; lists become strings (TensorBoard hparams take
    only scalars and strings)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        else:
            out[key] = str(v)
    return out


def append_metrics_json(path: Path, record: Mapping[str, Any]) -> None:
    """Append `record` to the JSON list in `path`, rewritten atomically and durably (temporary
    file, fsync, rename). Records of steps >= the new one are dropped first: a run resumed
    from an older last.pt replays those steps and validates them again. A file that does not
    parse (a crash of the host mid-write) is kept as ``<name>.corrupt`` and a new list begun,
    so the run goes on."""
    records: list = []
    if path.is_file():
        try:
            records = json.loads(path.read_text())
        except json.JSONDecodeError:
            os.replace(path, path.with_name(path.name + ".corrupt"))
            warnings.warn(
                f"{path}: not valid JSON; kept as {path.name}.corrupt, starting a new list", stacklevel=2
            )
    step = record.get("step")
    if step is not None:
        records = [
            r
            for r in records
            if not (isinstance(r, Mapping) and r.get("step") is not None and r["step"] >= step)
        ]
    records.append(dict(record))
    write_text_atomic(path, json.dumps(records, indent=2))


def new_window() -> dict[str, float]:
    """Sums of the training steps since the last train/ log line (`RunLogger.train_scalars`)."""
    return dict(loss=0.0, grad_norm=0.0, images=0, steps=0, t0=time.perf_counter())


class RunLogger:
    """TensorBoard writer of one run (rank 0)."""

    def __init__(self, run_dir: Path, cfg) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.writer = SummaryWriter(str(self.run_dir / "tb")) if cfg.tensorboard else None

    def scalars(self, values: Mapping[str, float], step: int, prefix: str = "") -> None:
        if self.writer is None:
            return
        for k, v in values.items():
            if isinstance(v, (int, float)) and v is not None and not isinstance(v, bool):
                self.writer.add_scalar(f"{prefix}{k}", v, step)

    def train_scalars(self, window: Mapping[str, float], state, optimizer, device: torch.device) -> None:
        """train/ scalars at ``state.step``: the window's mean loss and grad norm, images/s since
        ``window["t0"]``, peak memory (`memory_mib`), counters and every group's learning rate."""
        seconds = max(time.perf_counter() - window["t0"], 1e-9)
        mem_key, mem = memory_mib(device)
        values = {
            "loss": window["loss"] / window["steps"],
            "grad_norm": window["grad_norm"] / window["steps"],
            "images_per_s": window["images"] / seconds,
            mem_key: mem,
            "nonfinite_total": state.nonfinite_total,
            "epoch": state.epoch,
        }
        values.update({f"lr/{g.get('name', 'group')}": g["lr"] for g in optimizer.param_groups})
        self.scalars(values, state.step, prefix="train/")

    def image(self, tag: str, panel_rgb: np.ndarray, step: int) -> None:
        if self.writer is not None:
            self.writer.add_image(tag, panel_rgb, step, dataformats="HWC")

    def panel(self, tag: str, images01, gts, preds, step: int, data_cfg) -> None:
        """The `depth_panel` of the first ``logger.num_images`` samples, on the depth range of
        the ``data`` config."""
        if self.writer is None:
            return
        n = self.cfg.num_images
        rgb = depth_panel(
            images01[:n],
            gts[:n],
            preds[:n],
            max_depth=data_cfg.max_depth,
            min_depth=data_cfg.min_depth,
            max_error=self.cfg.max_error,
            cmap=self.cfg.cmap,
        )
        self.image(tag, rgb, step)

    def text(self, tag: str, text: str, step: int = 0) -> None:
        if self.writer is not None:
            self.writer.add_text(tag, text.replace("\n", "  \n"), step)

    def hparams(self, config: Mapping[str, Any], metrics: Mapping[str, float | None]) -> None:
        if self.writer is None:
            return
        final = {
            f"hparam/{k}": v for k, v in metrics.items() if isinstance(v, (int, float)) and v is not None
        }
        self.writer.add_hparams(flatten(config), final, run_name="hparams")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
