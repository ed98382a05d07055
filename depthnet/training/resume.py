"""The training checkpoint and how a run continues from one.

``last.pt`` holds the model, optimizer, scheduler and scaler states, the counters of
`TrainState`, the RNG state of the last step boundary and the resolved config;
`save_training_checkpoint` writes it (rank 0; ranks > 0 write their RNG state beside it) and
`resume_from` reads it back into a freshly built run, so that the resumed run continues
bit-exactly where the interrupted one stopped. A resume refuses a changed training config
(`config_changes`, except `RESUME_FREE_KEYS`) unless ``resume_allow_changes=true``.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from depthnet.checkpoint import load_checkpoint, load_state_dict_checked, model_checkpoint, save_checkpoint
from depthnet.files import write_atomic
from depthnet.training.config import ConfigError
from depthnet.training.logger import flatten
from depthnet.training.seed import capture_rng_state, restore_rng_state, seed_everything
from depthnet.training.signals import signals_deferred
from depthnet.training.state import Run, TrainState

log = logging.getLogger(__name__)


def resolved_config(cfg: DictConfig) -> dict[str, Any]:
    """The composed config as plain containers (saved in checkpoints), without a ``hydra`` node."""
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return OmegaConf.to_container(cfg, resolve=True)


# --------------------------------------------------------------------------- writing
def params_finite(net: torch.nn.Module) -> bool:
    """One device-to-host sync for all parameters."""
    flags = [torch.isfinite(p).all() for p in net.parameters()]
    return bool(torch.stack(flags).all()) if flags else True


def write_checkpoint(path: Path, payload: dict[str, Any]) -> Path:
    """`save_checkpoint` with Ctrl-C / SIGTERM held back until the file is complete."""
    with signals_deferred():
        return save_checkpoint(path, payload)


def rank_rng_path(path: Path, rank: int) -> Path:
    """Where rank ``rank`` > 0 keeps its RNG state next to ``path`` (``last.rank1.rng.pt``)."""
    return path.with_name(f"{path.stem}.rank{rank}.rng{path.suffix}")


def save_rank_rng(path: Path, rank: int, state: TrainState) -> None:
    """Ranks > 0 draw their own stochastic-depth masks (seeded seed + rank): each writes its
    RNG state beside rank 0's checkpoint, so a DDP resume restores every rank's stream."""
    write_checkpoint(rank_rng_path(path, rank), {"step": state.step, "rng": state.rng})


def save_training_checkpoint(run: Run, state: TrainState, path: Path) -> Path | None:
    """Full training state (rank 0; ranks > 0 write their RNG state beside it). Refuses to
    write non-finite weights over a good file."""
    if not run.dist.is_main:
        if params_finite(run.net):
            save_rank_rng(path, run.dist.rank, state)
        return None
    key = (
        state.step,
        state.best_step,
        state.epoch,
        state.batches_in_epoch,
        state.validated_step,
        state.pending_validation,
    )
    if key == run.last_saved and path.is_file():
        # already written at this step (e.g. ckpt_every_steps and the epoch end coincide): a
        # resume from either copy continues identically, so skip the second model+optimizer write
        return path
    if not params_finite(run.net):
        log.error("not writing %s: the model has non-finite parameters", path)
        return None
    t = run.cfg.trainer
    payload = model_checkpoint(
        run.net,
        optimizer=run.optimizer.state_dict(),
        scheduler=run.scheduler.state_dict(),
        scaler=run.scaler.state_dict() if run.scaler is not None else None,
        step=state.step,
        epoch=state.epoch,
        best_metric=state.best_metric,
        best_step=state.best_step,
        monitor=t.monitor,
        nonfinite_total=state.nonfinite_total,
        data_state={
            "epoch": state.epoch,
            "batches_in_epoch": state.batches_in_epoch,
            "seed": int(run.cfg.seed),
            "global_batch_size": int(t.batch_size),
            "world_size": run.dist.world_size,
            "validated_step": state.validated_step,
            "pending_validation": state.pending_validation,
        },
        rng=state.rng,
        config=run.config,
    )
    written = write_checkpoint(path, payload)
    run.last_saved = key
    return written


def save_best_checkpoint(run: Run, state: TrainState, metrics: dict[str, Any]) -> None:
    if run.dist.is_main and params_finite(run.net):
        write_checkpoint(
            run.ckpt_dir / "best.pt",
            model_checkpoint(
                run.net,
                step=state.step,
                epoch=state.epoch,
                monitor=run.cfg.trainer.monitor,
                best_metric=state.best_metric,
                metrics=metrics,
                config=run.config,
            ),
        )


# --------------------------------------------------------------------------- resuming
#: Config keys that may differ on resume: where the run lives and what it logs, how often it
#: validates and saves, how many loader workers (the data order is per-sample seeded), the
#: start-of-run guards.
RESUME_FREE_KEYS = (
    "resume",
    "resume_allow_changes",
    "overwrite",
    "paths.",
    "logger.",
    "task_name",
    "trainer.num_workers",
    "trainer.ckpt_every_steps",
    "trainer.val_every_steps",
    "trainer.val_every_epochs",
    "trainer.val_batch_size",
    "trainer.max_nonfinite",
    "trainer.depth_check_batches",
    "trainer.progress_bar",
    "trainer.device",
)


def config_changes(saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """Training keys whose value differs between a checkpoint's config and this run's
    (``key: saved -> current``), leaving out `RESUME_FREE_KEYS`."""
    a, b = flatten(saved or {}), flatten(current or {})
    changes = []
    for key in sorted(set(a) | set(b)):
        if any(key == f or (f.endswith(".") and key.startswith(f)) for f in RESUME_FREE_KEYS):
            continue
        if a.get(key, "<unset>") != b.get(key, "<unset>"):
            changes.append(f"{key}: {a.get(key, '<unset>')!r} -> {b.get(key, '<unset>')!r}")
    return changes


def check_resumable(run: Run, path: str | Path, ckpt: dict[str, Any]) -> None:
    """Refuse (`ConfigError`) a weights-only checkpoint, another global batch, or a changed
    training config (unless ``resume_allow_changes=true``: then warn that the continuation is
    not exact)."""
    missing = [k for k in ("optimizer", "scheduler", "step", "data_state", "rng") if k not in ckpt]
    if missing:
        raise ConfigError(
            f"resume={path}: not a training checkpoint (no {missing}); best.pt holds weights only"
        )
    data_state = ckpt["data_state"]
    if data_state["global_batch_size"] != run.cfg.trainer.batch_size:
        raise ConfigError(
            f"resume={path}: trainer.batch_size={run.cfg.trainer.batch_size} differs from the checkpoint's "
            f"{data_state['global_batch_size']}; resume with the same overrides"
        )
    changes = config_changes(ckpt.get("config"), run.config)
    if changes:
        listed = "; ".join(changes[:12]) + (f"; ... ({len(changes)} in all)" if len(changes) > 12 else "")
        if not run.cfg.get("resume_allow_changes", False):
            raise ConfigError(
                f"resume={path}: the config differs from the checkpoint's ({listed}). Resume with the same "
                "overrides to continue exactly, or add resume_allow_changes=true to continue anyway (the optimizer "
                "and schedule keep the checkpoint's state, so e.g. a new optim.lr does not take effect)"
            )
        log.warning(
            "resume=%s with a changed config (resume_allow_changes=true), not an exact continuation: %s",
            path,
            listed,
        )


def restore_rank_rng(path: Path, rank: int, state: TrainState, seed: int) -> None:
    """Rank ``rank``'s RNG for a resume from ``path`` at ``state.step``: its own saved state, or,
    if that file is missing or from another step, a fresh seed (warned: not exact)."""
    own = rank_rng_path(Path(path), rank)
    saved = (
        torch.load(own, map_location="cpu", weights_only=True) if own.is_file() else None
    )  # not a model file
    if saved is not None and int(saved["step"]) == state.step:
        state.rng = saved["rng"]
        restore_rng_state(state.rng)
        return
    log.warning(
        "rank %d: no RNG state for step %d in %s; reseeding with seed + rank + step (a DDP resume that "
        "is not bit-exact)",
        rank,
        state.step,
        own,
    )
    seed_everything(seed + rank + 1_000_003 * state.step)
    state.rng = capture_rng_state()


def resume_from(run: Run, path: str | Path) -> TrainState:
    """Load a ``last.pt`` into the run; returns the counters to continue from."""
    ckpt = load_checkpoint(path, map_location="cpu")
    check_resumable(run, path, ckpt)
    data_state = ckpt["data_state"]
    load_state_dict_checked(run.net, ckpt["model"], source=str(path))
    run.optimizer.load_state_dict(ckpt["optimizer"])
    run.scheduler.load_state_dict(ckpt["scheduler"])
    if run.scaler is not None and ckpt.get("scaler") is not None:
        run.scaler.load_state_dict(ckpt["scaler"])
    state = TrainState(
        step=int(ckpt["step"]),
        epoch=int(data_state["epoch"]),
        batches_in_epoch=int(data_state["batches_in_epoch"]),
        best_metric=ckpt.get("best_metric"),
        best_step=ckpt.get("best_step"),
        nonfinite_total=int(ckpt.get("nonfinite_total", 0)),
        rng=ckpt["rng"],
        validated_step=data_state.get("validated_step"),
        pending_validation=bool(data_state.get("pending_validation", False)),
    )
    if run.dist.rank == 0:
        restore_rng_state(state.rng)
    else:
        restore_rank_rng(Path(path), run.dist.rank, state, int(run.cfg.seed))
    log.info(
        "resumed from %s at step %d (epoch %d, batch %d)",
        path,
        state.step,
        state.epoch,
        state.batches_in_epoch,
    )
    return state


def start_state(run: Run) -> TrainState:
    """The counters a run starts from: a new run's, or those of ``cfg.resume`` (loaded into the
    run, with the best.pt beside it carried into this run's directory)."""
    if not run.cfg.resume:
        return TrainState(rng=capture_rng_state())
    state = resume_from(run, run.cfg.resume)
    if run.dist.is_main:
        carry_best_checkpoint(Path(run.cfg.resume), run.ckpt_dir)
    return state


def carry_best_checkpoint(resume_path: Path, ckpt_dir: Path) -> None:
    """Resuming into another run directory carries the best metric over, so it carries the
    best.pt that holds it too (else the new directory would have none until a later
    validation beats it). Nothing is copied onto the resumed file's own directory or over an
    existing best.pt."""
    src, dst = resume_path.parent / "best.pt", ckpt_dir / "best.pt"
    if src.resolve() == dst.resolve() or dst.exists() or not src.is_file():
        return
    write_atomic(dst, lambda tmp: shutil.copy2(src, tmp))  # atomic, like every checkpoint write
    log.info("resume: copied %s to %s", src, dst)
