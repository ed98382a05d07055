"""Nothing lost in training: a new training never replaces a run (refused before hydra writes
``.hydra/``, ``overwrite=true`` the only way through), the run-dir lock, SIGTERM handled like
Ctrl-C (exit 143), stale temporaries removed, no-valid-depth and ``cuda:N`` checks, the
validation progress bar above the log lines (depthnet.training.rundir / signals / loop,
depthnet/cli.py's launcher)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from train_utils import ROOT, TINY, make_cfg

from depthnet import cli
from depthnet.checkpoint import load_checkpoint
from depthnet.training import distributed as D
from depthnet.training import loop, resume, rundir
from depthnet.training.signals import EXIT_SIGTERM, Terminated, sigterm_as_interrupt

TWO_STEPS = [*TINY, "trainer.max_steps=2", "trainer.val_every_steps=null", "logger.image_every_steps=null"]


def _train_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _hashes(folder: Path) -> dict[str, str]:
    """Every file under `folder` -> its sha256 (what a refused command must leave unchanged)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 2-step CLI run with its .hydra/, train.log, checkpoints and metrics.json."""
    run = tmp_path_factory.mktemp("guard") / "run"
    out = _train_cli(*TWO_STEPS, f"hydra.run.dir={run}")
    assert out.returncode == 0, out.stderr[-3000:]
    return run


# --------------------------------------------------------------------------- item 8: the run dir
def test_a_new_training_into_a_run_is_refused_before_hydra_writes_anything(trained):
    before = _hashes(trained)
    out = _train_cli(*TWO_STEPS, f"hydra.run.dir={trained}")
    assert out.returncode == 2, out.stderr[-3000:]
    assert f"resume={trained}/checkpoints/last.pt" in out.stderr
    assert "overwrite=true" in out.stderr and "another hydra.run.dir" in out.stderr
    assert "Traceback" not in out.stderr
    assert _hashes(trained) == before  # .hydra/, train.log, checkpoints, metrics.json


def test_resuming_another_runs_checkpoint_into_a_run_is_refused(trained, tmp_path):
    other = tmp_path / "other" / "checkpoints"
    other.mkdir(parents=True)
    (other / "last.pt").write_bytes((trained / "checkpoints" / "last.pt").read_bytes())
    with pytest.raises(rundir.RunDirError, match="another run's checkpoint"):
        rundir.check_new_run(trained, other / "last.pt")
    rundir.check_new_run(trained, trained / "checkpoints" / "last.pt")  # its own: fine
    rundir.check_new_run(tmp_path / "fresh", other / "last.pt")  # into a new dir: fine


def test_a_refused_resume_leaves_the_runs_hydra_files(trained):
    """The resume's config differs (optim.lr): refused inside the run, after hydra composed
    the config; hydra's files went to .hydra.pending/ and are dropped, .hydra/ is untouched."""
    before = _hashes(trained / ".hydra")
    last = trained / "checkpoints" / "last.pt"
    ckpt_hash = hashlib.sha256(last.read_bytes()).hexdigest()
    out = _train_cli(*TWO_STEPS, f"resume={last}", "optim.lr=1e-3", f"hydra.run.dir={trained}")
    assert out.returncode != 0 and "the config differs" in out.stderr, out.stderr[-3000:]
    assert _hashes(trained / ".hydra") == before
    assert not (trained / cli.STAGED_SUBDIR).exists()
    assert hashlib.sha256(last.read_bytes()).hexdigest() == ckpt_hash
    assert not (trained / rundir.LOCK_NAME).exists()


@pytest.mark.slow
def test_evaluation_into_the_training_run_keeps_its_hydra_files(trained):
    before = _hashes(trained / ".hydra")
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "evaluate.py"),
            f"ckpt_path={trained / 'checkpoints' / 'best.pt'}",
            "data=synthetic",
            "data.height=64",
            "data.width=96",
            "data.num_test=1",
            "eval.figures=false",
            f"hydra.run.dir={trained}",
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert _hashes(trained / ".hydra") == before
    assert (trained / ".hydra-evaluate" / "config.yaml").is_file() and (trained / "results.json").is_file()


def test_overwrite_true_replaces_the_run(tmp_path):
    run = tmp_path / "run"
    assert _train_cli(*TWO_STEPS, f"hydra.run.dir={run}").returncode == 0
    (run / "checkpoints" / "stale_extra.pt").write_bytes(b"x")  # an output of the old run
    out = _train_cli(*TWO_STEPS, "trainer.max_steps=1", "overwrite=true", f"hydra.run.dir={run}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "overwrite=true: removed the previous run's" in out.stdout + out.stderr
    assert not (run / "checkpoints" / "stale_extra.pt").exists()
    assert load_checkpoint(run / "checkpoints" / "last.pt")["step"] == 1
    assert [r["step"] for r in json.loads((run / "metrics.json").read_text())] == [1]
    assert "overwrite=true" in (run / ".hydra" / "overrides.yaml").read_text()  # promoted at the start
    assert not (run / cli.STAGED_SUBDIR).exists() and not (run / rundir.LOCK_NAME).exists()


def test_quickstart_training_step_is_rerunnable():
    """scripts/quickstart.sh trains into the same $RUN/train on every run: explicitly overwritten."""
    script = (ROOT / "scripts" / "quickstart.sh").read_text().splitlines()
    lines = [ln for ln in script if ln.strip().startswith("$DEPTHNET train")]
    assert lines and all("overwrite=true" in ln and 'hydra.run.dir="$RUN/train"' in ln for ln in lines)


def test_launcher_reads_the_overrides_it_checks():
    argv = [
        "experiment=quickstart",
        "hydra.run.dir='runs/a b'",
        "+resume=x.pt",
        "++overwrite=True",
        "resume=y",
    ]
    assert cli.override(argv, "hydra.run.dir") == "runs/a b"
    assert cli.override(argv, "resume") == "y" and cli.override(argv, "overwrite") == "True"
    assert cli.override(argv, "seed") is None
    # --cfg, --help and sweeps run no task in hydra.run.dir: nothing to check
    assert cli.precheck("train", ["hydra.run.dir=/nonexistent", "--cfg", "job"]) == (None, [])


# --------------------------------------------------------------------------- item 8: the lock
def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _write_lock(run: Path, pid: int) -> None:
    run.mkdir(parents=True, exist_ok=True)
    holder = {"pid": pid, "host": socket.gethostname(), "since": "earlier"}
    (run / rundir.LOCK_NAME).write_text(json.dumps(holder))


def test_a_live_lock_stops_a_second_training_and_a_stale_one_is_taken_over(tmp_path, caplog):
    run = tmp_path / "run"
    _write_lock(run, os.getpid())  # a live process (this one) holds it
    error, _ = cli.precheck("train", [*TWO_STEPS, f"hydra.run.dir={run}"])
    assert error is not None and f"pid {os.getpid()}" in error and rundir.LOCK_NAME in error
    with pytest.raises(rundir.RunLockedError, match="in use by another training"):
        loop.main(make_cfg(run))
    assert json.loads((run / rundir.LOCK_NAME).read_text())["pid"] == os.getpid()  # not taken
    assert not (run / "checkpoints").exists()

    _write_lock(run, _dead_pid())  # a kill -9 left it
    assert rundir.lock_holder(run) is None
    with caplog.at_level(logging.WARNING, logger="depthnet"):
        summary = loop.main(make_cfg(run, *TWO_STEPS[len(TINY) :]))
    assert summary["steps"] == 2 and "stale lock" in caplog.text
    assert not (run / rundir.LOCK_NAME).exists()  # released at the end


def test_lock_of_a_reused_pid_is_stale(tmp_path):
    """The lock records the holder's process start time: the same pid, started later, is another process."""
    with rundir.RunLock(tmp_path) as lock:
        holder = json.loads(lock.path.read_text())
        assert holder["pid"] == os.getpid() and rundir.lock_holder(tmp_path) is not None
        if holder["process_start"] is not None:  # Linux /proc
            holder["process_start"] = str(int(holder["process_start"]) + 1)
            lock.path.write_text(json.dumps(holder))
            assert rundir.lock_holder(tmp_path) is None
    assert not lock.path.exists() or rundir.lock_holder(tmp_path) is None


# --------------------------------------------------------------------------- item 9: SIGTERM
def test_sigterm_saves_the_last_completed_step_and_exits_143(tmp_path):
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        *TINY,
        "trainer.max_steps=500",
        "trainer.ckpt_every_steps=1",
        "trainer.val_every_steps=null",
        "logger.image_every_steps=null",
        f"hydra.run.dir={run}",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    last = run / "checkpoints" / "last.pt"
    try:
        deadline = time.monotonic() + 240
        while not last.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert last.exists(), "no checkpoint written"
        time.sleep(1.0)  # a few more steps, then SIGTERM mid-whatever
        os.kill(proc.pid, signal.SIGTERM)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == EXIT_SIGTERM == 143, output[-3000:]
    assert "Traceback" not in output
    # the signal lands between steps (the last completed one is saved) or inside an optimizer
    # update (nothing is saved; the log names the step the last regular save holds)
    found = re.search(
        r"interrupted at step (\d+): |interrupted in the middle of update \d+: .* holds step (\d+)", output
    )
    assert found, output[-3000:]
    step = int(found.group(1) or found.group(2))
    ckpt = load_checkpoint(last)
    assert ckpt["step"] == step >= 1
    data = ckpt["data_state"]  # 4 steps per epoch: the data counters agree with the step
    assert data["epoch"] * 4 + data["batches_in_epoch"] == step
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())
    assert not list(last.parent.glob(".*.tmp")) and not (run / rundir.LOCK_NAME).exists()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_in_the_middle_of_a_checkpoint_write_waits_for_the_file(tmp_path, monkeypatch, signum):
    """The signal arrives inside torch.save (between its records): the file is still completed,
    then the interruption is raised as itself (Terminated / KeyboardInterrupt), not as the
    RuntimeError a zip writer cut in half would give."""
    real_save = torch.save

    def save_and_get_signalled(obj, f, *args, **kwargs):
        os.kill(os.getpid(), signum)
        time.sleep(0.05)  # a Python handler would run here, inside the write
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", save_and_get_signalled)
    path = tmp_path / "last.pt"
    expected = Terminated if signum == signal.SIGTERM else KeyboardInterrupt
    with sigterm_as_interrupt(), pytest.raises(expected) as raised:
        resume.write_checkpoint(path, {"step": 7, "x": torch.arange(1000)})
    assert type(raised.value) is expected
    monkeypatch.setattr(torch, "save", real_save)
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["step"] == 7 and torch.equal(ckpt["x"], torch.arange(1000))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_temporaries_a_kill_left_are_removed_at_the_next_start(tmp_path):
    summary = loop.main(make_cfg(tmp_path, *TWO_STEPS[len(TINY) :]))
    ckpt_dir = tmp_path / "checkpoints"
    left = [
        ckpt_dir / ".last.pt.k2j3h4.tmp",
        ckpt_dir / ".best.pt.copy.tmp",
        tmp_path / ".metrics.json.x1y2.tmp",
    ]
    for p in left:
        p.write_bytes(b"half a file")
    keep = ckpt_dir / "notes.tmp"  # not a name an atomic write uses
    keep.write_bytes(b"mine")
    loop.main(make_cfg(tmp_path, *TWO_STEPS[len(TINY) :], f"resume={ckpt_dir / 'last.pt'}"))  # a finished run
    assert summary["steps"] == 2 and not any(p.exists() for p in left) and keep.exists()


# --------------------------------------------------------------------------- item 14: no valid depth
def test_training_without_valid_depth_stops_with_a_message(tmp_path):
    """Every ground-truth pixel below the loss's min_depth: the loss is 0 on every batch."""
    with pytest.raises(loop.NoValidDepthError, match=r"no valid depth in the first 3 training batches"):
        loop.main(
            make_cfg(
                tmp_path,
                "+loss.overrides.min_depth=1000",
                "trainer.depth_check_batches=3",
                "trainer.ckpt_every_steps=100",
            )
        )
    assert not (tmp_path / "checkpoints").exists() and not (tmp_path / rundir.LOCK_NAME).exists()


# --------------------------------------------------------------------------- issue 14 item 5
def test_cuda_n_is_parsed_against_the_device_count(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert D.resolve_device("cuda:1") == torch.device("cuda", 1)
    assert D.resolve_device("cuda") == torch.device("cuda")
    with pytest.raises(ValueError, match=r"trainer.device=cuda:2: this machine has 2 CUDA device\(s\)"):
        D.resolve_device("cuda:2")
    for bad in ("cuda:x", "cuda:-1", "gpu:0", "cuda:"):
        with pytest.raises(ValueError, match="trainer.device must be auto, cpu, cuda or cuda:N"):
            D.resolve_device(bad)
    monkeypatch.setattr(D.dist, "is_torchelastic_launched", lambda: True)
    with pytest.raises(ValueError, match="under torchrun"):
        D.resolve_device("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match="no CUDA device is available"):
        D.resolve_device("cuda:0")


def test_validation_progress_bar_and_log_lines_do_not_share_a_line(tmp_path, capsys):
    """A console handler on stderr, where tqdm draws: every log line starts on a cleared line."""
    logger = logging.getLogger("depthnet")
    handler = logging.StreamHandler(sys.stderr)
    saved = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        loop.main(make_cfg(tmp_path, "trainer.progress_bar=true", "trainer.max_steps=3"))
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved)
    err = capsys.readouterr().err
    assert "val:" in err  # the validation bar
    starts = [i for i in range(len(err)) if err.startswith("val step 3", i)]
    assert starts
    for i in starts:
        before = err[:i].rsplit("\n", 1)[-1].rsplit("\r", 1)[-1]
        assert before == "", f"log line glued to {before!r}"
