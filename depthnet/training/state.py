"""The state of one training run: `Run` (what the steps read: model, optimizer, loaders, the run
folder) and `TrainState` (the counters saved in every checkpoint). The loop (`loop`) and the
checkpointing (`resume`) both use them; neither imports the other for them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig
from torch.utils.data import DataLoader

from depthnet.training import distributed as D

if TYPE_CHECKING:
    from depthnet.training.logger import RunLogger
    from depthnet.training.seed import EpochSeededDataset


@dataclass
class TrainState:
    """Counters saved in every checkpoint (with the RNG state of the last step boundary)."""

    step: int = 0  # optimizer steps done (skipped non-finite steps do not count)
    epoch: int = 0  # current epoch, 0-based
    batches_in_epoch: int = 0  # global batches of `epoch` already consumed
    best_metric: float | None = None
    best_step: int | None = None
    nonfinite_total: int = 0
    nonfinite_in_row: int = 0
    rng: dict[str, Any] = field(default_factory=dict)
    validated_step: int | None = None  # step of the last completed validation
    pending_validation: bool = False  # a validation was started at `step` and has not finished


@dataclass
class Run:
    """Everything `train_one_epoch` and `validate` need (references, not a framework)."""

    cfg: DictConfig
    dist: D.DistInfo
    model: torch.nn.Module  # maybe DDP- and/or compile-wrapped
    net: torch.nn.Module  # the plain network
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    scaler: torch.amp.GradScaler | None
    loss_fn: torch.nn.Module
    train_set: EpochSeededDataset
    train_sampler: D.ResumableDistributedSampler
    train_loader: DataLoader
    val_loader: DataLoader | None
    total_steps: int
    steps_per_epoch: int
    run_dir: Path
    logger: RunLogger | None
    amp_dtype: torch.dtype | None = None  # autocast dtype of trainer.precision (None: fp32)
    consistent: bool = True  # False while parameters are being updated
    last_saved: tuple | None = None  # counters of the last last.pt this process wrote
    config: dict[str, Any] = field(default_factory=dict)  # resolved_config(cfg), saved in checkpoints
    depth_checked: int = 0  # batches of this process checked for valid depth (`check_valid_depth`)
    depth_seen: bool = False  # a valid depth pixel was seen: the check is done

    @property
    def ckpt_dir(self) -> Path:
        return self.run_dir / "checkpoints"
