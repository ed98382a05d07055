"""The training loop, run in-process on the real configs shrunk to depthnet_b0 at 64x96
(depthnet.training.loop): outputs, train-then-load, resume, interruption, guards, config checks,
precision / accumulation / memory switches."""

from __future__ import annotations

import json
import logging
import warnings

import pytest
import torch
from train_utils import make_cfg, state_dicts_equal, tb_image_tags, tb_scalars

from depthnet.checkpoint import load_checkpoint
from depthnet.data import build_dataset
from depthnet.inference import predict_depth
from depthnet.metrics import DepthMetricAccumulator
from depthnet.models.pretrained import from_pretrained
from depthnet.training import loop, resume
from depthnet.training.config import ConfigError, autocast_dtype, check_config
from depthnet.training.distributed import StrideSampler
from depthnet.training.logger import append_metrics_json
from depthnet.training.seed import capture_rng_state, restore_rng_state


def _train(run_dir, *overrides):
    return loop.main(make_cfg(run_dir, *overrides))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """One tiny 6-step run shared by the read-only tests."""
    run_dir = tmp_path_factory.mktemp("run")
    summary = _train(run_dir)
    return run_dir, summary


# --------------------------------------------------------------------------- outputs
def test_run_writes_checkpoints_metrics_and_tensorboard(finished_run):
    run_dir, summary = finished_run
    assert summary["steps"] == 6
    assert (run_dir / "checkpoints" / "last.pt").is_file()
    assert (run_dir / "checkpoints" / "best.pt").is_file()
    records = json.loads((run_dir / "metrics.json").read_text())
    assert [r["step"] for r in records] == [3, 6]  # every 3 steps; the last one at the end
    assert all(r["num_images"] == 3 and r["protocol"]["split"] == "val" for r in records)
    assert summary["final_metrics"]["abs_rel"] == records[-1]["abs_rel"]
    scalars = tb_scalars(run_dir / "tb")
    for tag in (
        "train/loss",
        "train/grad_norm",
        "train/images_per_s",
        "train/peak_rss_mib",
        "train/lr/decoder",
        "train/lr/encoder",
        "val/abs_rel",
        "val/d1",
    ):
        assert tag in scalars, tag
    assert [s for s, _ in scalars["train/loss"]] == [1, 2, 3, 4, 5, 6]
    assert {"train/panel", "val/panel"} <= tb_image_tags(run_dir / "tb")
    assert list((run_dir / "tb" / "hparams").glob("events.out.tfevents.*"))


def test_checkpoint_contents_load_with_weights_only(finished_run):
    run_dir, _ = finished_run
    ckpt = load_checkpoint(run_dir / "checkpoints" / "last.pt")  # weights_only=True inside
    for key in (
        "model",
        "model_config",
        "optimizer",
        "scheduler",
        "scaler",
        "step",
        "epoch",
        "best_metric",
        "config",
        "version",
        "rng",
        "data_state",
    ):
        assert key in ckpt, key
    assert ckpt["step"] == 6 and ckpt["epoch"] == 1  # 4 steps per epoch
    assert ckpt["data_state"]["batches_in_epoch"] == 2
    assert ckpt["config"]["model"]["name"] == "depthnet_b0"
    assert ckpt["config"]["data"]["height"] == 64
    assert not any(k.startswith(("module.", "_orig_mod.")) for k in ckpt["model"])
    restore_rng_state(ckpt["rng"])  # the saved RNG state is usable as it is
    best = load_checkpoint(run_dir / "checkpoints" / "best.pt")
    assert best["monitor"] == "abs_rel"
    assert best["best_metric"] == pytest.approx(
        min(r["abs_rel"] for r in json.loads((run_dir / "metrics.json").read_text()))
    )


def test_train_then_load_model_rebuilds_the_network(finished_run):
    run_dir, summary = finished_run
    model, ckpt = (
        from_pretrained(run_dir / "checkpoints" / "last.pt"),
        load_checkpoint(run_dir / "checkpoints" / "last.pt"),
    )
    assert model.config.name == "depthnet_b0"
    assert model.config.max_depth == 10.0 and model.config.drop_path_rate == 0.0
    assert state_dicts_equal(model.state_dict(), ckpt["model"]) == []
    cfg = make_cfg(run_dir)
    val = build_dataset(cfg.data, "val")
    acc = DepthMetricAccumulator(
        min_depth=cfg.data.min_depth, max_depth=cfg.data.max_depth, crop=cfg.data.eval_crop
    )
    images = torch.stack([val[i]["image"] for i in range(len(val))])
    gts = torch.stack([val[i]["depth"] for i in range(len(val))])
    acc.update_batch(predict_depth(model, images), gts)
    # the rebuilt network reproduces the run's own final validation
    assert acc.compute()["abs_rel"] == pytest.approx(summary["final_metrics"]["abs_rel"], rel=1e-5)


# --------------------------------------------------------------------------- resume
RESUME = [
    "model.overrides.drop_path_rate=0.2",
    "data.augment.rotate_deg=2.5",
]  # randomness that must be restored


def _interrupt_at(monkeypatch, call: int, exc=KeyboardInterrupt):
    real, calls = loop.train_step, {"n": 0}

    def step(run, batches):
        calls["n"] += 1
        if calls["n"] == call:
            raise exc("simulated interruption")
        return real(run, batches)

    monkeypatch.setattr(loop, "train_step", step)


def test_resume_after_interruption_is_bit_identical(tmp_path, monkeypatch):
    # uninterrupted: 6 steps over two epochs (4 steps each)
    _train(tmp_path / "full", *RESUME)
    full = load_checkpoint(tmp_path / "full" / "checkpoints" / "last.pt")

    # interrupted during step 4 (after 3 completed steps, between the regular saves at 2 and 4)
    _interrupt_at(monkeypatch, 4)
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "cut", *RESUME)
    cut = load_checkpoint(tmp_path / "cut" / "checkpoints" / "last.pt")
    assert cut["step"] == 3 and cut["data_state"]["batches_in_epoch"] == 3
    monkeypatch.undo()

    _train(tmp_path / "cut", *RESUME, f"resume={tmp_path / 'cut' / 'checkpoints' / 'last.pt'}")
    resumed = load_checkpoint(tmp_path / "cut" / "checkpoints" / "last.pt")
    assert resumed["step"] == full["step"] == 6
    assert state_dicts_equal(resumed["model"], full["model"]) == []
    assert len(resumed["optimizer"]["state"]) == len(full["optimizer"]["state"])
    for a, b in zip(resumed["optimizer"]["state"].values(), full["optimizer"]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    assert resumed["scheduler"]["_last_lr"] == full["scheduler"]["_last_lr"]
    assert torch.equal(resumed["rng"]["torch"], full["rng"]["torch"])
    # the loss curve continues exactly (per-step scalars of both event-file sets)
    full_loss = dict(tb_scalars(tmp_path / "full" / "tb")["train/loss"])
    cut_loss = dict(tb_scalars(tmp_path / "cut" / "tb")["train/loss"])
    assert cut_loss == full_loss
    records = json.loads((tmp_path / "cut" / "metrics.json").read_text())
    assert [r["step"] for r in records] == [3, 6]


def test_exception_mid_run_writes_last_checkpoint(tmp_path, monkeypatch):
    _interrupt_at(monkeypatch, 2, exc=RuntimeError)
    with pytest.raises(RuntimeError, match="simulated"):
        _train(tmp_path, "trainer.ckpt_every_steps=100")
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"] == 1


def test_interruption_inside_an_optimizer_update_keeps_the_last_regular_save(tmp_path, monkeypatch, caplog):
    """Ctrl-C inside ``optimizer.step`` of update 4: the parameters are half-written, so nothing
    is saved over last.pt (the regular save of step 2 stays) and the log says which step it holds."""
    real, calls = torch.optim.AdamW.step, {"n": 0}

    def step(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", step)
    with caplog.at_level(logging.WARNING, logger="depthnet"), pytest.raises(KeyboardInterrupt):
        _train(tmp_path, *RESUME)
    last = tmp_path / "checkpoints" / "last.pt"
    assert load_checkpoint(last)["step"] == 2
    assert (
        f"interrupted in the middle of update 4: not saved (its parameters are half-written); {last} holds step 2"
        in caplog.text
    )
    assert "interrupted at step" not in caplog.text


def test_resume_refuses_a_weights_only_checkpoint(finished_run, tmp_path):
    run_dir, _ = finished_run
    with pytest.raises(ValueError, match="not a training checkpoint"):
        _train(tmp_path, f"resume={run_dir / 'checkpoints' / 'best.pt'}")


def test_interruption_during_validation_repeats_it_on_resume(tmp_path, monkeypatch):
    """last.pt written while the step-3 validation ran is marked pending: the resumed run
    validates step 3 before going on, so metrics.json matches an uninterrupted run's."""
    real = loop.validate

    def cut(run, step):
        raise KeyboardInterrupt("simulated interruption during validation")

    monkeypatch.setattr(loop, "validate", cut)
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path)
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt["step"] == 3 and ckpt["data_state"]["pending_validation"] is True
    monkeypatch.setattr(loop, "validate", real)
    _train(tmp_path, f"resume={tmp_path / 'checkpoints' / 'last.pt'}")
    assert [r["step"] for r in json.loads((tmp_path / "metrics.json").read_text())] == [3, 6]


def test_epoch_end_checkpoint_holds_the_new_epoch_and_a_finished_run_is_not_revalidated(tmp_path):
    """With 4 steps per epoch and last.pt every 2 steps, the in-epoch save at step 4 is followed
    by the epoch-end save (epoch 1, batch 0), not skipped as a duplicate; resuming the finished
    run adds no second record of its last step; resuming into a new directory carries best.pt."""
    first = tmp_path / "first"
    _train(first, "trainer.max_steps=4", "trainer.val_every_epochs=1")
    ckpt = load_checkpoint(first / "checkpoints" / "last.pt")
    assert ckpt["step"] == 4 and (ckpt["data_state"]["epoch"], ckpt["data_state"]["batches_in_epoch"]) == (
        1,
        0,
    )
    records = [r["step"] for r in json.loads((first / "metrics.json").read_text())]
    _train(
        first,
        "trainer.max_steps=4",
        "trainer.val_every_epochs=1",
        f"resume={first / 'checkpoints' / 'last.pt'}",
    )
    assert [r["step"] for r in json.loads((first / "metrics.json").read_text())] == records
    second = tmp_path / "second"
    _train(
        second,
        "trainer.max_steps=4",
        "trainer.val_every_epochs=1",
        f"resume={first / 'checkpoints' / 'last.pt'}",
    )
    assert (
        load_checkpoint(second / "checkpoints" / "best.pt")["best_metric"]
        == load_checkpoint(first / "checkpoints" / "best.pt")["best_metric"]
    )


def test_resume_with_changed_training_keys_is_refused_unless_allowed(finished_run, tmp_path):
    """A resume continues exactly only with the same overrides: a changed lr, seed or model
    key is refused naming the key (the optimizer and schedule would keep the old values, the
    data order would change), and continues with a warning under resume_allow_changes=true."""
    run_dir, _ = finished_run
    last = run_dir / "checkpoints" / "last.pt"
    with pytest.raises(ValueError, match=r"optim\.lr: 0\.0005 -> 0\.001.*seed: 42 -> 7"):
        _train(tmp_path / "a", f"resume={last}", "optim.lr=1e-3", "seed=7", "trainer.max_steps=8")
    assert not (tmp_path / "a" / "checkpoints").exists()
    summary = _train(
        tmp_path / "b",
        f"resume={last}",
        "trainer.max_steps=8",
        "resume_allow_changes=true",
        "trainer.ckpt_every_steps=1",
    )
    assert summary["steps"] == 8
    # what may differ: where the run lives, logging, validation/checkpoint frequency, workers
    assert resume.config_changes(
        {"paths": {"output_dir": "x"}, "trainer": {"num_workers": 0, "epochs": 2}},
        {"paths": {"output_dir": "y"}, "trainer": {"num_workers": 4, "epochs": 3}},
    ) == ["trainer.epochs: 2 -> 3"]


def test_each_ddp_rank_resumes_its_own_rng_stream(tmp_path, caplog):
    """Ranks > 0 save their RNG state beside last.pt; on resume each restores its own (not rank
    0's, which would give every rank the same stochastic-depth masks); a missing or stale file
    falls back to a fresh seed with a warning."""
    path = tmp_path / "last.pt"
    torch.manual_seed(123)
    state = resume.TrainState(step=5, rng=capture_rng_state())
    expected = torch.rand(4)  # what rank 1 draws next in the uninterrupted run
    resume.save_rank_rng(path, 1, state)
    assert resume.rank_rng_path(path, 1).name == "last.rank1.rng.pt"
    torch.manual_seed(0)  # rank 0's stream, restored from last.pt
    resumed = resume.TrainState(step=5, rng=capture_rng_state())
    resume.restore_rank_rng(path, 1, resumed, seed=42)
    assert torch.equal(torch.rand(4), expected)
    stale = resume.TrainState(step=6, rng={})
    with caplog.at_level("WARNING"):
        resume.restore_rank_rng(path, 1, stale, seed=42)
    assert "no RNG state for step 6" in caplog.text and stale.rng


# --------------------------------------------------------------------------- guards
class _NaNAfter(torch.nn.Module):
    """Wraps the real loss; returns NaN on the calls listed in `bad` (1-based)."""

    def __init__(self, loss, bad):
        super().__init__()
        self.loss, self.bad, self.calls = loss, bad, 0

    def forward(self, pred, gt):
        self.calls += 1
        out = self.loss(pred, gt)
        return out * float("nan") if self.bad(self.calls) else out


def _nan_loss(monkeypatch, bad):
    real = loop.build_loss
    monkeypatch.setattr(loop, "build_loss", lambda cfg: _NaNAfter(real(cfg), bad))


def test_isolated_nonfinite_losses_are_skipped_and_counted(tmp_path, monkeypatch):
    _nan_loss(monkeypatch, lambda n: n in (2, 3))
    with pytest.warns(UserWarning, match="non-finite loss"):
        summary = _train(tmp_path, "trainer.max_nonfinite=3")
    assert summary["steps"] == 6 and summary["nonfinite_total"] == 2
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt["nonfinite_total"] == 2
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


def test_consecutive_nonfinite_losses_stop_without_touching_the_checkpoint(tmp_path, monkeypatch):
    _nan_loss(monkeypatch, lambda n: n > 2)  # two good steps (last.pt at step 2), then NaN forever
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(loop.NonFiniteLossError, match="trainer.max_nonfinite=3"):
            _train(tmp_path, "trainer.max_nonfinite=3")
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt["step"] == 2
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


def test_nan_weights_are_never_written(tmp_path, monkeypatch):
    real = loop.train_step

    def poison_in_step_4(run, batches):
        out = real(run, batches)
        if run.scheduler.last_epoch == 4:  # the 4th update counts, then its weights turn NaN:
            with torch.no_grad():  # the step-4 saves (ckpt_every_steps=2, epoch end) must refuse
                next(run.net.parameters()).fill_(float("nan"))
        return out

    monkeypatch.setattr(loop, "train_step", poison_in_step_4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(loop.NonFiniteLossError):
            _train(tmp_path, "trainer.max_nonfinite=2")
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt["step"] == 2  # the step-4 save was refused
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


@pytest.mark.parametrize(
    "overrides, field",
    [
        (["data.augment.crop_height=128", "data.augment.crop_width=96"], "data.augment.crop_height"),
        (["data.augment.crop_height=48", "data.augment.crop_width=64"], "multiple of 32"),
        (["data.height=80"], "data.height=80 must be a multiple of 32"),
        (["trainer.batch_size=0"], "trainer.batch_size"),
        (["trainer.batch_size=3", "trainer.accumulate_grad_batches=2"], "trainer.batch_size"),
        (["model.name=depthnet_b9"], "model.name"),
        (["model.pretrained=/nonexistent/mit_b0.pth"], "model.pretrained"),
        (["trainer.precision=int8_static"], "trainer.precision"),  # an ONNX-only precision
        (["trainer.precision=fp64"], "trainer.precision"),
        (["trainer.monitor=accuracy"], "trainer.monitor"),
        (["resume=/nonexistent/last.pt"], "resume"),
        (["optim.name=sgd"], "optim.name"),
        (["optim.lr=-1"], "optim.lr"),
        (["optim.weight_decay=-0.1"], "optim.weight_decay"),
        (["sched.name=bogus"], "sched.name"),
        (["sched.min_lr_ratio=-0.5"], "sched.min_lr_ratio"),  # would drive the lr negative
        (["sched.warmup_start_factor=-1"], "sched.warmup_start_factor"),
        (["sched=glpdepth", "sched.power=-1"], "sched.power"),
        (["sched=one_cycle", "sched.div_factor=-1"], "sched.div_factor"),
        (["loss.preset=bogus"], "loss.preset"),
        (["trainer.device=tpu"], "trainer.device"),
        (["trainer.device=cuda:x"], "trainer.device"),
        (["seed=abc"], "seed must be an integer"),
        (["seed=-1"], "seed must be an integer"),
        (["seed=1.5"], "seed must be an integer"),
        (["seed=true"], "seed must be an integer"),
        (["trainer.epochs=-2"], "trainer.epochs"),
        (["trainer.num_workers=-1"], "trainer.num_workers"),
        (["trainer.depth_check_batches=-1"], "trainer.depth_check_batches"),
        (["logger.image_every_steps=-3"], "logger.image_every_steps"),
        (["logger.num_images=-1"], "logger.num_images"),
        (["overwrite=maybe"], "overwrite must be true or false"),
    ],
)
def test_invalid_config_fails_at_start_naming_the_field(tmp_path, overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        _train(tmp_path, *overrides)
    assert not (tmp_path / "checkpoints").exists()


@pytest.mark.parametrize("experiment", ["nyu_paper", "glpdepth_baseline"])
def test_paper_experiments_require_pretrained_weights(tmp_path, experiment):
    cfg = make_cfg(tmp_path, f"experiment={experiment}", tiny=False)
    assert cfg.trainer.epochs == {"nyu_paper": 50, "glpdepth_baseline": 25}[experiment]
    assert cfg.trainer.batch_size == {"nyu_paper": 10, "glpdepth_baseline": 12}[experiment]
    assert (cfg.data.augment.crop_height, cfg.data.augment.crop_width) == (448, 576)
    with pytest.raises(ConfigError, match=r"model\.pretrained is required"):
        loop.main(cfg)


# --------------------------------------------------------------------------- switches
def _final_params(run_dir):
    return load_checkpoint(run_dir / "checkpoints" / "last.pt")["model"]


SHORT = [
    "trainer.max_steps=2",
    "trainer.val_every_steps=null",
    "trainer.val_at_end=false",
    "logger.image_every_steps=null",
]
PER_IMAGE = ["+loss.overrides.per_image=true"]  # quickstart's glpdepth loss, averaged over images


def test_gradient_accumulation_matches_the_full_batch(tmp_path):
    """Exact for a loss averaged over images (`per_image`); a batch-pooled loss pools each
    micro-batch on its own, as GLPDepth and BTS pool per GPU (docs/training.md)."""
    _train(tmp_path / "full", *SHORT, *PER_IMAGE, "trainer.batch_size=4")
    _train(
        tmp_path / "accum", *SHORT, *PER_IMAGE, "trainer.batch_size=4", "trainer.accumulate_grad_batches=2"
    )
    a, b = _final_params(tmp_path / "full"), _final_params(tmp_path / "accum")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)


def test_pooled_loss_with_accumulation_says_it_pools_per_micro_batch(tmp_path, caplog):
    caplog.set_level("INFO", logger="depthnet.training.loop")
    _train(tmp_path, *SHORT, "trainer.batch_size=4", "trainer.accumulate_grad_batches=2")
    assert "loss pooled over each micro-batch of 2 images (2 pools per step)" in caplog.text


def test_grad_checkpointing_gives_identical_training(tmp_path):
    _train(tmp_path / "plain", *SHORT, "model.overrides.drop_path_rate=0.1")
    _train(tmp_path / "ckpt", *SHORT, "model.overrides.drop_path_rate=0.1", "trainer.grad_checkpointing=true")
    assert state_dicts_equal(_final_params(tmp_path / "plain"), _final_params(tmp_path / "ckpt")) == []


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_trains_with_fp32_loss(tmp_path, monkeypatch, precision):
    dtypes = []  # (prediction, loss) dtypes of every training step
    real_build_loss = loop.build_loss

    def recording_loss(cfg):
        fn = real_build_loss(cfg)

        class Recording(torch.nn.Module):
            def forward(self, pred, gt):
                out = fn(pred, gt)
                dtypes.append((pred.dtype, out.dtype))
                return out

        return Recording()

    monkeypatch.setattr(loop, "build_loss", recording_loss)
    summary = _train(tmp_path, *SHORT, f"trainer.precision={precision}")
    half = torch.bfloat16 if precision == "bf16" else torch.float16
    assert dtypes and any(p == half for p, _ in dtypes)  # the network really ran in reduced precision ...
    assert all(loss == torch.float32 for _, loss in dtypes)  # ... and the loss was fp32
    assert summary["steps"] == 2 and summary["nonfinite_total"] == 0
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert (ckpt["scaler"] is not None) == (precision == "fp16")
    assert all(v.dtype != torch.float16 and v.dtype != torch.bfloat16 for v in ckpt["model"].values())
    assert all(v.isfinite().all() for v in ckpt["model"].values())


def test_trainer_precision_names_map_to_one_autocast_dtype():
    """depthnet.precision's training names and synonyms; 32 (the configs' value) is fp32."""
    assert autocast_dtype(32) is autocast_dtype("fp32") is None
    assert autocast_dtype("bf16") == torch.bfloat16
    assert autocast_dtype("fp16") == autocast_dtype("16") == torch.float16
    with pytest.raises(ValueError, match="trainer.precision: 'int8_dynamic' is not available for training"):
        autocast_dtype("int8_dynamic")


def test_channels_last_and_compile_train_the_same_and_save_plain_keys(tmp_path):
    _train(tmp_path / "plain", *SHORT)
    summary = _train(
        tmp_path / "fast",
        *SHORT,
        "trainer.channels_last=true",
        "trainer.compile=true",
        "trainer.compile_backend=eager",
    )
    assert summary["steps"] == 2
    ckpt = load_checkpoint(tmp_path / "fast" / "checkpoints" / "last.pt")
    assert not any("_orig_mod" in k for k in ckpt["model"])
    a, b = _final_params(tmp_path / "plain"), _final_params(tmp_path / "fast")
    assert a.keys() == b.keys()
    for k in a:  # same maths in another memory layout: equal up to summation order
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)


def test_dataloader_workers_and_determinism_switch_do_not_change_training(tmp_path):
    # augmentation is seeded per sample, so the worker count cannot change what is trained on
    _train(tmp_path / "main", *SHORT, "data.augment.rotate_deg=2.5")
    _train(
        tmp_path / "workers",
        *SHORT,
        "data.augment.rotate_deg=2.5",
        "trainer.num_workers=2",
        "trainer.deterministic=true",
    )
    assert state_dicts_equal(_final_params(tmp_path / "main"), _final_params(tmp_path / "workers")) == []


def test_glpdepth_recipe_groups_train(tmp_path):
    # BatchNorm decoder, Adam, the GLPDepth schedule and loss: the groups of experiment=glpdepth_baseline
    summary = _train(
        tmp_path,
        *SHORT,
        "model=glpdepth_b0",
        "loss=glpdepth",
        "optim=adam",
        "sched=glpdepth",
        "trainer.max_steps=4",
        "trainer.val_at_end=true",
    )
    assert summary["steps"] == 4 and summary["final_metrics"]["abs_rel"] is not None
    model, ckpt = (
        from_pretrained(tmp_path / "checkpoints" / "last.pt"),
        load_checkpoint(tmp_path / "checkpoints" / "last.pt"),
    )
    assert model.config.arch == "glpdepth" and ckpt["config"]["optim"]["name"] == "adam"
    assert ckpt["optimizer"]["param_groups"][0]["lr"] > 0


def test_max_steps_overrides_epochs(tmp_path):
    summary = _train(tmp_path, *SHORT, "trainer.max_steps=5", "trainer.epochs=1")  # 4 steps per epoch
    assert summary["steps"] == 5 and summary["epochs"] == 1


def test_stride_sampler_covers_each_sample_once_without_padding():
    shards = [list(StrideSampler(7, r, 3)) for r in range(3)]
    assert sorted(i for s in shards for i in s) == list(range(7))
    assert [len(StrideSampler(7, r, 3)) for r in range(3)] == [3, 2, 2]


def test_rng_state_round_trip():
    state = capture_rng_state()
    a = torch.rand(3)
    restore_rng_state(state)
    assert torch.equal(a, torch.rand(3))


def test_metrics_json_replays_drop_later_records_and_a_corrupt_file_does_not_stop_the_run(tmp_path):
    """A run resumed from an older last.pt validates replayed steps again: their old records
    go; a metrics.json a host crash left unparsable is set aside instead of raising."""
    path = tmp_path / "metrics.json"
    for step in (50, 100, 75):  # 100 was validated, then the run resumed from step 50
        append_metrics_json(path, {"step": step})
    assert [r["step"] for r in json.loads(path.read_text())] == [50, 75]
    path.write_text("")
    with pytest.warns(UserWarning, match="not valid JSON"):
        append_metrics_json(path, {"step": 125})
    assert json.loads(path.read_text()) == [{"step": 125}] and (tmp_path / "metrics.json.corrupt").exists()


def test_a_huggingface_folder_is_accepted_as_pretrained_weights(tmp_path):
    """model.pretrained may be a file (mit_b4.pth) or an HF nvidia/mit-b4 folder: the start-of-run
    check must not refuse the folder (the loader reads it)."""
    folder = tmp_path / "nvidia-mit-b0"
    folder.mkdir()
    check_config(make_cfg(tmp_path, f"model.pretrained={folder}"))
    with pytest.raises(ConfigError, match="file or folder not found"):
        check_config(make_cfg(tmp_path, f"model.pretrained={tmp_path / 'nope'}"))


def test_epoch_end_does_not_validate_a_step_the_step_schedule_just_validated(tmp_path, monkeypatch):
    """val_every_steps=4 and val_every_epochs=1 with 4 steps per epoch both fall on step 4:
    one validation there, not two."""
    real, steps = loop.validate, []

    def counted(run, step):
        steps.append(step)
        return real(run, step)

    monkeypatch.setattr(loop, "validate", counted)
    _train(tmp_path, "trainer.val_every_steps=4", "trainer.val_every_epochs=1")
    assert steps == [4, 6]
