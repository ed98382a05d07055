"""``train.py`` from the command line (hydra) and under ``torchrun`` (DDP, gloo on CPU)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import torch
from train_utils import ROOT, TINY, tb_scalars

from depthnet.checkpoint import load_checkpoint

# DDP vs one process, same global batch: the per-step losses may differ only by float
# summation order (gradients averaged over 2 ranks vs one batch gradient), amplified by 6 Adam steps
DDP_LOSS_ATOL = 1e-4


def _cli(*args: str, torchrun: int = 0, timeout: float = 120) -> subprocess.CompletedProcess:
    launcher = (
        [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={torchrun}"]
        if torchrun
        else [sys.executable]
    )
    return subprocess.run(
        [*launcher, str(ROOT / "train.py"), *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def test_cli_trains_into_the_hydra_run_dir(tmp_path):
    run_dir = tmp_path / "run"
    out = _cli(*TINY, "trainer.max_steps=2", "trainer.val_every_steps=null", f"hydra.run.dir={run_dir}")
    assert out.returncode == 0, out.stderr[-3000:]
    for rel in (
        "checkpoints/last.pt",
        "checkpoints/best.pt",
        "metrics.json",
        "tb",
        ".hydra/config.yaml",
        "train.log",
    ):
        assert (run_dir / rel).exists(), rel
    ckpt = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert ckpt["step"] == 2
    assert ckpt["config"]["paths"]["output_dir"] == str(run_dir)
    assert "done: 2 steps" in (run_dir / "train.log").read_text()


def test_cli_fails_clearly_without_pretrained_weights(tmp_path):
    # data.root given (an empty folder): the experiment's own requirement is what stops it
    out = _cli("experiment=nyu_paper", f"data.root={tmp_path}", f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2
    assert "model.pretrained is required" in out.stderr
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_killed_process_leaves_a_loadable_last_checkpoint(tmp_path):
    """SIGKILL (no handler runs) at an arbitrary moment while last.pt is rewritten every step."""
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        *TINY,
        "trainer.max_steps=500",
        "trainer.ckpt_every_steps=1",
        "trainer.val_every_steps=null",
        "logger.image_every_steps=null",
        f"hydra.run.dir={run_dir}",
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = run_dir / "checkpoints" / "last.pt"
    try:
        deadline = time.monotonic() + 120
        while not last.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert last.exists(), "no checkpoint written"
        time.sleep(0.7)  # a few more rewrites, then kill mid-whatever
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ckpt = load_checkpoint(last)
    assert ckpt["step"] >= 1
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


@pytest.mark.slow
def test_ddp_two_cpu_processes_match_one_process(tmp_path):
    common = [
        *TINY,
        "+loss.overrides.per_image=true",  # a pooled loss pools per rank (docs/training.md)
        "trainer.batch_size=4",
        "trainer.max_steps=6",
        "data.num_train=16",
        "data.num_val=5",
        "trainer.val_every_steps=3",
        "trainer.val_batch_size=2",
        "logger.image_every_steps=null",
    ]
    single = _cli(*common, f"hydra.run.dir={tmp_path / 'single'}")
    assert single.returncode == 0, single.stderr[-3000:]
    ddp = _cli(*common, f"hydra.run.dir={tmp_path / 'ddp'}", torchrun=2)
    assert ddp.returncode == 0, ddp.stderr[-3000:]

    one = dict(tb_scalars(tmp_path / "single" / "tb")["train/loss"])
    two = dict(tb_scalars(tmp_path / "ddp" / "tb")["train/loss"])
    assert sorted(one) == sorted(two) == [1, 2, 3, 4, 5, 6]
    diffs = [abs(one[s] - two[s]) for s in one]
    print(
        f"DDP vs single-process loss curve: max abs diff {max(diffs):.2e} over {len(diffs)} steps "
        f"({', '.join(f'{d:.1e}' for d in diffs)})"
    )
    assert max(diffs) < DDP_LOSS_ATOL
    assert diffs[0] < 1e-5  # same weights and samples at step 1: only float summation order differs

    # rank 0 wrote one set of outputs; validation saw each of the 5 images exactly once
    records = json.loads((tmp_path / "ddp" / "metrics.json").read_text())
    assert [r["step"] for r in records] == [3, 6]
    assert all(r["num_images"] == 5 for r in records)
    single_records = json.loads((tmp_path / "single" / "metrics.json").read_text())
    assert records[-1]["abs_rel"] == pytest.approx(single_records[-1]["abs_rel"], rel=1e-3)
    a = load_checkpoint(tmp_path / "single" / "checkpoints" / "last.pt")
    b = load_checkpoint(tmp_path / "ddp" / "checkpoints" / "last.pt")
    assert b["data_state"]["world_size"] == 2
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-3, atol=1e-4, msg=k)
