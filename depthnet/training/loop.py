"""The training loop: `main(cfg)` -> `setup` -> `train_one_epoch` / `validate` -> checkpoint,
in the torchvision references manner (small functions, state in one checkpoint).

Run layout (the hydra run dir, ``paths.output_dir``)::

    RUN/checkpoints/last.pt   every trainer.ckpt_every_steps, at each epoch end, at the end,
                              and when the run is interrupted (Ctrl-C, SIGTERM, an exception)
    RUN/checkpoints/best.pt   model of the best validation ``trainer.monitor`` so far
    RUN/tb/                   TensorBoard scalars, image panels, hparams
    RUN/metrics.json          one record per validation
    RUN/.train.lock           pid and host of the training writing here (`depthnet.training.rundir`)

Conventions: ``trainer.batch_size`` is the *global* batch of one optimizer step (summed over
ranks and accumulation micro-batches), so a recipe means the same on 1 or N GPUs; a
"step" is one optimizer step; the learning-rate schedule is computed from the real number of
steps (``trainer.max_steps`` or ``epochs x steps per epoch``). What a checkpoint holds and how
a run resumes from one: `depthnet.training.resume`; what setup builds: `depthnet.training.build`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from depthnet.inference import model_input, predict_depth
from depthnet.metrics import HIGHER_IS_BETTER, DepthMetricAccumulator, format_metrics
from depthnet.training import distributed as D
from depthnet.training.build import build_loaders, build_loss, build_network, total_training_steps, wrap_model
from depthnet.training.config import autocast_dtype, check_config, micro_batch_size
from depthnet.training.logger import RunLogger, append_metrics_json, new_window
from depthnet.training.optim import build_optimizer, build_scheduler, schedule_kwargs
from depthnet.training.resume import (
    resolved_config,
    save_best_checkpoint,
    save_training_checkpoint,
    start_state,
)
from depthnet.training.rundir import RunLock, check_new_run, clear_run, remove_stale_temporaries, resumes_in
from depthnet.training.seed import (
    capture_rng_state,
    configure_determinism,
    seed_everything,
)
from depthnet.training.signals import EXIT_SIGTERM, Terminated, sigterm_as_interrupt
from depthnet.training.state import Run, TrainState

log = logging.getLogger(__name__)


class NonFiniteLossError(RuntimeError):
    """Too many consecutive non-finite losses / gradients (``trainer.max_nonfinite``)."""


class NoValidDepthError(RuntimeError):
    """No sample of the first ``trainer.depth_check_batches`` batches had a valid depth pixel."""


# --------------------------------------------------------------------------- setup
def setup(cfg: DictConfig, dist: D.DistInfo) -> tuple[Run, TrainState]:
    """Build data, model, optimiser, schedule and logger; resume when ``cfg.resume`` is set."""
    t = cfg.trainer
    seed_everything(cfg.seed + dist.rank)
    configure_determinism(bool(t.deterministic))
    run_dir = Path(cfg.paths.output_dir)
    train_set, sampler, train_loader, val_loader = build_loaders(cfg, dist)
    steps_per_epoch = len(train_loader) // int(t.accumulate_grad_batches)
    if steps_per_epoch < 1:
        raise ValueError(
            f"trainer.batch_size={t.batch_size} leaves no full batch in the {len(train_set)} training samples"
        )
    total_steps = total_training_steps(cfg, steps_per_epoch)
    schedule_kwargs(cfg.sched, total_steps)  # a warmup longer than the run fails here, before the build
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank
    net = build_network(cfg)
    seed_everything(cfg.seed + dist.rank)
    model = wrap_model(net, cfg, dist)
    optimizer = build_optimizer(net, cfg.optim)
    amp_dtype = autocast_dtype(t.precision)
    run = Run(
        cfg=cfg,
        dist=dist,
        model=model,
        net=net,
        optimizer=optimizer,
        scheduler=build_scheduler(optimizer, cfg.sched, total_steps),
        scaler=torch.amp.GradScaler(dist.device.type) if amp_dtype == torch.float16 else None,
        loss_fn=build_loss(cfg.loss),
        train_set=train_set,
        train_sampler=sampler,
        train_loader=train_loader,
        val_loader=val_loader,
        total_steps=total_steps,
        steps_per_epoch=steps_per_epoch,
        run_dir=run_dir,
        logger=RunLogger(run_dir, cfg.logger) if dist.is_main else None,
        amp_dtype=amp_dtype,
        config=resolved_config(cfg),
    )
    return run, start_state(run)


# --------------------------------------------------------------------------- training
def autocast(run: Run):
    if run.amp_dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=run.dist.device.type, dtype=run.amp_dtype)


def train_step(run: Run, micro_batches) -> tuple[float, float, bool, tuple]:
    """One optimizer step over `trainer.accumulate_grad_batches` micro-batches.

    Returns ``(global mean loss, grad norm, stepped, last micro-batch (images, gts, preds))``.
    A non-finite loss or gradient skips the update on every rank (grads are all-reduced, the
    loss flag too, so all ranks agree). While `check_valid_depth` is pending, the valid depth
    pixels of the step (all ranks) are counted in the same all-reduce and checked.
    """
    cfg, device = run.cfg.trainer, run.dist.device
    accum = len(micro_batches)
    loss_sum = torch.zeros((), device=device)
    valid = torch.zeros((), device=device)
    checking = not run.depth_seen and bool(cfg.depth_check_batches)
    min_depth = float(getattr(run.loss_fn, "min_depth", run.cfg.data.min_depth))
    ddp = D.ddp_module(run.model)
    for i, batch in enumerate(micro_batches):
        images = batch["image"].to(device, non_blocking=True)
        gts = batch["depth"].to(device, non_blocking=True)
        if checking:  # the loss's valid pixels: finite ground truth > its min_depth
            valid += (torch.isfinite(gts) & (gts > min_depth)).sum()
        if cfg.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        sync = i == accum - 1 or ddp is None  # gradients all-reduced on the last micro-batch only
        with contextlib.nullcontext() if sync else ddp.no_sync():
            with autocast(run):
                preds = run.model(model_input(images, run.net))
            loss = run.loss_fn(preds, gts)  # float32, autocast disabled inside
            scaled = loss / accum
            (run.scaler.scale(scaled) if run.scaler is not None else scaled).backward()
        loss_sum += loss.detach()
    # [mean loss over ranks, number of ranks with a non-finite loss, valid depth pixels]
    stats = torch.stack([loss_sum / accum, (~torch.isfinite(loss_sum)).float(), valid.float()])
    stats = D.all_reduce_sum(stats)

    if run.scaler is not None:
        run.scaler.unscale_(run.optimizer)
    if cfg.grad_clip_norm:
        total_norm = torch.nn.utils.clip_grad_norm_(run.net.parameters(), cfg.grad_clip_norm)
    else:  # the norm is logged; clipping at inf would rewrite every gradient times 1.0
        grads = [p.grad for p in run.net.parameters() if p.grad is not None]
        total_norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros((), device=device)
    # one device-to-host transfer per step for the loss, the non-finite flag and the norm
    loss_total, n_bad, n_valid, grad_norm = torch.cat([stats, total_norm.to(stats.dtype)[None]]).tolist()
    if checking:
        check_valid_depth(run, n_valid, min_depth)  # before an update that could learn nothing
    loss_bad = n_bad > 0
    mean_loss = loss_total / run.dist.world_size
    stepped = not loss_bad and (math.isfinite(grad_norm) or run.scaler is not None)
    if stepped:
        run.consistent = False  # until the caller has counted the step (see train_one_epoch)
        if run.scaler is not None:  # fp16: the scaler itself skips steps with inf/nan gradients (overflow)
            run.scaler.step(run.optimizer)
        else:
            run.optimizer.step()
        run.scheduler.step()
    if run.scaler is not None:
        run.scaler.update()
    run.optimizer.zero_grad(set_to_none=True)
    return mean_loss, grad_norm, stepped, (images, gts, preds.detach())


def check_valid_depth(run: Run, n_valid: float, min_depth: float) -> None:
    """Stop with `NoValidDepthError` when none of the first ``trainer.depth_check_batches``
    global batches of this process has a valid depth pixel: the loss is 0 on such batches and
    the run would finish having learned nothing (a wrong ``data.root``, depth scale or range)."""
    run.depth_checked += 1
    if n_valid > 0:
        run.depth_seen = True
        return
    n = int(run.cfg.trainer.depth_check_batches)
    if run.depth_checked >= min(n, run.total_steps):
        d = run.cfg.data
        raise NoValidDepthError(
            f"no valid depth in the first {run.depth_checked} training batches ({run.depth_checked} x "
            f"{run.cfg.trainer.batch_size} samples of data.name={d.name}, data.root={d.get('root')}): every "
            f"ground-truth pixel is a hole, non-finite or <= the loss's min_depth {min_depth:g} m, so the loss "
            "is 0 and nothing would be learned; stopping (last.pt is not updated). Check data.root, the depth "
            "files' units (data.depth_scale) and data.min_depth / data.max_depth "
            "(trainer.depth_check_batches=null turns this check off)"
        )


def skip_nonfinite_step(run: Run, state: TrainState, loss: float, grad_norm: float) -> None:
    """Count a skipped update; stop after ``trainer.max_nonfinite`` in a row."""
    state.nonfinite_total += 1
    state.nonfinite_in_row += 1
    state.rng = capture_rng_state()  # the skipped step consumed randomness too: keep it with the counters
    warnings.warn(
        f"step {state.step}: non-finite loss or gradient (loss {loss}, grad norm {grad_norm}); "
        f"update skipped ({state.nonfinite_in_row} in a row, {state.nonfinite_total} in total)",
        stacklevel=3,
    )
    limit = run.cfg.trainer.max_nonfinite
    if state.nonfinite_in_row >= limit:
        last_pt = run.ckpt_dir / "last.pt"
        kept = f"The last good checkpoint is {last_pt} (not overwritten)."
        kept = kept if last_pt.is_file() else "No checkpoint had been written yet."
        raise NonFiniteLossError(
            f"{state.nonfinite_in_row} non-finite losses/gradients in a row at step {state.step} "
            f"(trainer.max_nonfinite={limit}); stopping. {kept} Try a lower optim.lr, "
            f"trainer.grad_clip_norm, or trainer.precision=32."
        )


def log_step(run: Run, state: TrainState, window: dict, loss: float, grad_norm: float, last, progress):
    """Progress bar, train/ scalars every ``logger.log_every_steps`` and the train panel every
    ``logger.image_every_steps``; returns the window the next steps add to."""
    lcfg = run.cfg.logger
    window["loss"] += loss
    window["grad_norm"] += grad_norm
    window["images"] += run.cfg.trainer.batch_size
    window["steps"] += 1
    if progress is not None:
        lr = run.optimizer.param_groups[0]["lr"]
        progress.update(1)
        progress.set_postfix(loss=f"{loss:.4f}", lr=f"{lr:.2e}", epoch=state.epoch, refresh=False)
    if state.step % lcfg.log_every_steps == 0:
        if run.logger is not None:  # CUDA peak memory since the last log line
            run.logger.train_scalars(window, state, run.optimizer, run.dist.device)
        window = new_window()
        if run.dist.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(run.dist.device)
    if run.logger is not None and lcfg.image_every_steps and state.step % lcfg.image_every_steps == 0:
        run.logger.panel("train/panel", *last, state.step, run.cfg.data)
    return window


def train_one_epoch(run: Run, state: TrainState, progress: tqdm | None) -> None:
    """Consume the rest of epoch ``state.epoch`` (from ``state.batches_in_epoch``), stopping
    early at ``total_steps``; validates, logs and checkpoints on the way."""
    cfg = run.cfg.trainer
    accum = int(cfg.accumulate_grad_batches)
    run.model.train()
    run.train_set.set_epoch(state.epoch)
    run.train_sampler.set_epoch(state.epoch)
    micro = micro_batch_size(run.cfg, run.dist.world_size)
    run.train_sampler.set_start(state.batches_in_epoch * accum * micro)
    batches = iter(run.train_loader)
    window = new_window()
    while state.batches_in_epoch < run.steps_per_epoch and state.step < run.total_steps:
        loss, grad_norm, stepped, last = train_step(run, [next(batches) for _ in range(accum)])
        state.batches_in_epoch += 1
        if not stepped:
            skip_nonfinite_step(run, state, loss, grad_norm)
            continue
        state.step += 1
        state.nonfinite_in_row = 0
        state.rng = capture_rng_state()
        run.consistent = True  # parameters, optimizer, scheduler and counters agree again
        window = log_step(run, state, window, loss, grad_norm, last, progress)
        paused = time.perf_counter()
        if cfg.val_every_steps and state.step % cfg.val_every_steps == 0 and state.step < run.total_steps:
            run_validation(run, state)
        if cfg.ckpt_every_steps and state.step % cfg.ckpt_every_steps == 0:
            save_training_checkpoint(run, state, run.ckpt_dir / "last.pt")
        window["t0"] += time.perf_counter() - paused  # images/s counts training time only
    if state.batches_in_epoch >= run.steps_per_epoch:
        state.epoch += 1
        state.batches_in_epoch = 0


# --------------------------------------------------------------------------- validation
@torch.no_grad()
def validate(run: Run, step: int) -> dict[str, Any]:
    """Metrics of the val split (data config's crop and depth range), all ranks all-reduced.
    The first `logger.num_images` images go to an image panel."""
    cfg = run.cfg
    net, device = run.net, run.dist.device
    acc = DepthMetricAccumulator(
        min_depth=cfg.data.min_depth, max_depth=cfg.data.max_depth, crop=cfg.data.eval_crop
    )
    was_training = net.training
    net.eval()
    panel: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
    show = run.dist.is_main and cfg.trainer.progress_bar  # under the training bar, cleared when done
    batches = tqdm(run.val_loader, desc="val", leave=False, dynamic_ncols=True, disable=not show)
    for batch in batches:
        images, gts = batch["image"].to(device), batch["depth"]
        size, tta = tuple(gts.shape[-2:]), cfg.trainer.val_flip_tta
        preds = (
            predict_depth(net, images, flip_tta=tta, resize_to_multiple=True, output_size=size).float().cpu()
        )
        acc.update_batch(preds, gts)
        need = cfg.logger.num_images - len(panel)
        if need > 0:
            panel.extend(zip(batch["image"][:need], gts[:need], preds[:need]))  # the CPU copies
    net.train(was_training)
    acc.all_reduce()
    metrics = acc.compute()
    if run.logger is not None and panel:
        run.logger.panel("val/panel", *(torch.stack(x) for x in zip(*panel)), step, cfg.data)
    return metrics


def is_better(value: float | None, best: float | None, monitor: str) -> bool:
    if value is None:
        return False
    if best is None:
        return True
    return value > best if monitor in HIGHER_IS_BETTER else value < best


def run_validation(run: Run, state: TrainState) -> dict[str, Any]:
    """Validate at ``state.step``, record it and track the best checkpoint. While it runs the
    state is marked ``pending_validation``, so a run interrupted here repeats it on resume."""
    t0 = time.perf_counter()
    state.pending_validation = True
    metrics = validate(run, state.step)
    data, monitor = run.cfg.data, run.cfg.trainer.monitor
    improved = is_better(metrics.get(monitor), state.best_metric, monitor)
    if improved:
        state.best_metric, state.best_step = float(metrics[monitor]), state.step
    if run.dist.is_main:
        protocol = dict(split="val", crop=data.eval_crop, min_depth=data.min_depth, max_depth=data.max_depth)
        protocol["flip_tta"] = run.cfg.trainer.val_flip_tta
        record = {"step": state.step, "epoch": state.epoch, **metrics, "best": improved, "protocol": protocol}
        append_metrics_json(run.run_dir / "metrics.json", record)
        if run.logger is not None:
            run.logger.scalars({k: v for k, v in metrics.items() if v is not None}, state.step, prefix="val/")
        log.info(
            "val step %d: %s (%d images, %.1fs)%s",
            state.step,
            format_metrics(metrics),
            metrics["num_images"],
            time.perf_counter() - t0,
            "  * best" if improved else "",
        )
        if improved:
            save_best_checkpoint(run, state, metrics)
    state.pending_validation, state.validated_step = False, state.step
    return metrics


# --------------------------------------------------------------------------- the run
def fit(run: Run, state: TrainState, progress: tqdm) -> dict[str, Any]:
    """Epochs to ``total_steps`` with their validations and checkpoints; the final metrics."""
    t = run.cfg.trainer
    if state.pending_validation and run.val_loader is not None:
        log.info("resume: repeating the validation at step %d that the interruption cut short", state.step)
        run_validation(run, state)
    while state.step < run.total_steps:
        epoch = state.epoch
        train_one_epoch(run, state, progress)
        if state.epoch == epoch:
            continue
        due = t.val_every_epochs and state.epoch % t.val_every_epochs == 0 and state.step < run.total_steps
        if due and state.validated_step != state.step:  # not twice when val_every_steps hit the same step
            run_validation(run, state)
        save_training_checkpoint(run, state, run.ckpt_dir / "last.pt")
    final: dict[str, Any] = {}
    if run.val_loader is not None and t.val_at_end:
        if state.validated_step == state.step:  # e.g. resuming a run that had already finished
            log.info("step %d is already validated (see %s)", state.step, run.run_dir / "metrics.json")
        else:
            final = run_validation(run, state)
    save_training_checkpoint(run, state, run.ckpt_dir / "last.pt")
    return final


def save_on_interruption(run: Run, state: TrainState, start_step: int) -> None:
    """last.pt of the last completed step, when this process advanced the run and is not
    in the middle of an update (then the parameters are half-written: nothing is saved, and
    the log names the checkpoint that stays)."""
    if state.step <= start_step:
        return
    if not run.consistent:
        if not run.dist.is_main:  # rank 0 writes last.pt and says which step it holds
            return
        last = run.ckpt_dir / "last.pt"
        kept = (
            f"{last} holds step {run.last_saved[0]}"
            if run.last_saved is not None and last.is_file()
            else "this process wrote no checkpoint yet"
        )
        log.warning(
            "interrupted in the middle of update %d: not saved (its parameters are half-written); %s",
            state.step + 1,
            kept,
        )
        return
    path = save_training_checkpoint(run, state, run.ckpt_dir / "last.pt")
    if path is not None:
        again = " (the validation it was running is repeated on resume)" if state.pending_validation else ""
        log.warning("interrupted at step %d: %s holds this step%s", state.step, path, again)


def summarise(run: Run, state: TrainState, final: dict[str, Any], elapsed: float, start_step: int) -> dict:
    """The run's summary; rank 0 also logs it and writes the TensorBoard hparams."""
    t = run.cfg.trainer
    summary = {
        "steps": state.step,
        "epochs": state.epoch,
        "seconds": elapsed,
        "nonfinite_total": state.nonfinite_total,
        "monitor": t.monitor,
        "best_metric": state.best_metric,
        "best_step": state.best_step,
        "final_metrics": final,
        "run_dir": str(run.run_dir),
    }
    if run.dist.is_main:
        done, rate = state.step - start_step, (state.step - start_step) / max(elapsed, 1e-9)
        results = format_metrics(final) if final else "no validation"
        log.info("done: %d steps in %.1f min (%.2f steps/s); %s", done, elapsed / 60, rate, results)
        best = (t.monitor, state.best_metric, state.best_step)
        log.info("best %s %s at step %s; checkpoints in %s", *best, run.ckpt_dir)
        final_scalars = {k: v for k, v in final.items() if k in ("abs_rel", "rmse", "d1")}
        run.logger.hparams(run.config, {f"best_{t.monitor}": state.best_metric, **final_scalars})
        run.logger.close()
    return summary


def train(cfg: DictConfig, dist: D.DistInfo, on_start: Callable[[], None] | None = None) -> dict[str, Any]:
    """Train to ``total_steps``; returns a summary (final val metrics, best, counters).
    ``on_start`` runs once the run is set up (config, resume and data checked)."""
    run, state = setup(cfg, dist)
    if on_start is not None:
        on_start()
    t = cfg.trainer
    if dist.is_main:
        steps = (run.total_steps, run.steps_per_epoch, t.batch_size, dist.world_size)
        accum = (micro_batch_size(cfg, dist.world_size), t.accumulate_grad_batches, dist.device)
        message = (
            "run dir %s: %s, %d steps (%d per epoch), global batch %d (%d ranks x %d micro x %d accum), %s"
        )
        log.info(message, run.run_dir, cfg.model.name, *steps, *accum)
        pools = dist.world_size * int(t.accumulate_grad_batches)
        if pools > 1 and not getattr(run.loss_fn, "per_image", True):
            log.info(
                "loss pooled over each micro-batch of %d images (%d pools per step), as GLPDepth and "
                "BTS pool per GPU: not the loss of one batch of %d",
                micro_batch_size(cfg, dist.world_size),
                pools,
                t.batch_size,
            )
        run.logger.text("config", OmegaConf.to_yaml(run.config))
    show = dist.is_main and t.progress_bar
    progress = tqdm(
        total=run.total_steps, initial=state.step, desc="train", dynamic_ncols=True, disable=not show
    )
    t0, start_step = time.perf_counter(), state.step
    try:
        final = fit(run, state, progress)
    except (NonFiniteLossError, NoValidDepthError):
        raise  # the last regular last.pt stays as it is
    except BaseException:
        save_on_interruption(run, state, start_step)
        raise
    finally:
        progress.close()
    return summarise(run, state, final, time.perf_counter() - t0, start_step)


def console_loggers() -> list[logging.Logger]:
    """The root and ``depthnet`` loggers that print to stdout / stderr (hydra's job logging
    gives the root one): `logging_redirect_tqdm` makes them write above the progress bars."""
    streams = (sys.stdout, sys.stderr)
    return [
        lg
        for lg in (logging.getLogger(), logging.getLogger("depthnet"))
        if any(isinstance(h, logging.StreamHandler) and h.stream in streams for h in lg.handlers)
    ]


@contextlib.contextmanager
def claim_run_dir(cfg: DictConfig, dist: D.DistInfo):
    """Rank 0 holds the run directory's lock while the block runs, then refuses a directory that
    holds another run (unless ``overwrite=true``, which removes that run's outputs) and deletes
    the temporary files a killed write left; other ranks only check (they write nothing)."""
    run_dir, resume, overwrite = Path(cfg.paths.output_dir), cfg.resume, bool(cfg.overwrite)
    if not dist.is_main:
        check_new_run(run_dir, resume, overwrite)
        yield
        return
    with RunLock(run_dir):
        check_new_run(run_dir, resume, overwrite)
        if overwrite and not resumes_in(run_dir, resume):
            clear_run(run_dir)
        remove_stale_temporaries(run_dir)
        yield


def main(cfg: DictConfig, on_start: Callable[[], None] | None = None) -> dict[str, Any]:
    """Check the config, join the process group (torchrun), claim the run directory and train.
    SIGTERM is handled like Ctrl-C (last.pt of the last completed step), then ``SystemExit(143)``."""
    check_config(cfg)
    dist = D.init_distributed(cfg.trainer.device)
    check_config(cfg, world_size=dist.world_size)
    if not dist.is_main:
        logging.getLogger("depthnet").setLevel(logging.WARNING)
    try:
        with (
            sigterm_as_interrupt(),
            claim_run_dir(cfg, dist),
            logging_redirect_tqdm(loggers=console_loggers()),
        ):
            return train(cfg, dist, on_start)
    except Terminated:
        log.warning("terminated by SIGTERM: exit status %d", EXIT_SIGTERM)
        raise SystemExit(EXIT_SIGTERM) from None
    finally:
        D.cleanup_distributed()
