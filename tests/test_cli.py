"""The ``depthnet`` command line (depthnet/cli.py): help for every subcommand, dispatch, hydra's
overrides and options passed through, runs from another directory, missing extras."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from train_utils import TINY

from depthnet.cli import COMMANDS, EXTRAS, config_groups

ROOT = Path(__file__).resolve().parents[1]
_DEPLOY = importlib.util.find_spec("depthnet.station")
#: depthnet.station of this checkout (a shared venv's editable install of another checkout can resolve it elsewhere)
HAS_DEPLOY = _DEPLOY is not None and any(
    Path(p).is_relative_to(ROOT) for p in _DEPLOY.submodule_search_locations or ()
)
needs_deploy = pytest.mark.skipif(not HAS_DEPLOY, reason="depthnet.station not in this tree")

#: TINY, two steps, no validation: the shortest training run that writes checkpoints
TWO_STEPS = [*TINY, "trainer.max_steps=2", "trainer.val_every_steps=null", "logger.image_every_steps=null"]

#: a meta-path finder that makes the named modules (and their submodules) uninstalled, put first by `-c`
BLOCK = """
import sys
class _NotInstalled:
    def find_spec(self, name, path=None, target=None):
        if any(name == b or name.startswith(b + ".") for b in {blocked!r}):
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, _NotInstalled())
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def depthnet(*args: str, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    """``python -m depthnet ARGS`` in `cwd`, importing this tree's package."""
    return subprocess.run(
        [sys.executable, "-m", "depthnet", *args],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def without(blocked: set[str], code: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """Python `code` run with the modules `blocked` made uninstalled."""
    return subprocess.run(
        [sys.executable, "-c", BLOCK.format(blocked=blocked) + code, *args],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )


CLI_MAIN = "from depthnet.cli import main; raise SystemExit(main(sys.argv[1:]))"


def test_help_lists_every_command_with_one_line(tmp_path):
    out = depthnet("--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    for name, cmd in COMMANDS.items():
        assert f"  {name}" in out.stdout and cmd.help in out.stdout, name
        assert "\n" not in cmd.help
    assert {"train", "evaluate", "export", "ground-station", "calibrate", "prepare-nyu", "tables"} <= set(
        COMMANDS
    )
    assert depthnet("--version", cwd=tmp_path).stdout.startswith("depthnet ")


def test_no_command_and_unknown_command_exit_2(tmp_path):
    none = depthnet(cwd=tmp_path)
    assert none.returncode == 2 and "usage: depthnet COMMAND" in none.stderr
    typo = depthnet("trian", cwd=tmp_path)
    assert typo.returncode == 2 and "did you mean 'train'" in typo.stderr


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=needs_deploy) if n == "ground-station" else n for n in COMMANDS]
)
def test_every_subcommand_help(name, tmp_path):
    out = depthnet(name, "--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "usage:" in out.stdout
    if COMMANDS[name].config is not None:
        assert f"usage: depthnet {name} [group=option] [key=value ...]" in out.stdout
        assert "config groups (group=option):" in out.stdout and "--cfg job" in out.stdout
        assert "== Configuration groups ==" in out.stdout  # hydra's own help follows
        assert f"{COMMANDS[name].job} is powered by Hydra" in out.stdout
    assert not any(tmp_path.iterdir()), "help wrote files"


def test_train_help_lists_groups_and_options_of_the_shipped_configs():
    groups = config_groups("train")
    assert {"model", "data", "loss", "optim", "sched", "trainer", "logger", "experiment"} <= set(groups)
    assert "quickstart" in groups["experiment"] and "depthnet_b0" in groups["model"]
    assert config_groups("eval").keys() == {"data", "paths"}
    assert "hydra/job_logging" not in config_groups("export")


def test_hydra_cfg_job_passes_through_without_a_run_folder(tmp_path):
    out = depthnet("train", "experiment=quickstart", "trainer.max_steps=2", "--cfg", "job", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    cfg = yaml.safe_load(out.stdout)
    assert cfg["trainer"]["max_steps"] == 2 and cfg["task_name"] == "quickstart"
    assert not any(tmp_path.iterdir())


def test_bad_override_is_one_line_naming_it(tmp_path):
    out = depthnet("train", "experiment=no_such_experiment", f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path)
    assert out.returncode == 2 and "depthnet train: error: experiment=no_such_experiment" in out.stderr
    assert (
        "quickstart" in out.stderr and "HYDRA_FULL_ERROR" not in out.stderr and not (tmp_path / "r").exists()
    )
    assert not (tmp_path / "r" / "checkpoints").exists()


@pytest.mark.slow
def test_train_from_another_directory_writes_the_hydra_run(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run_dir = tmp_path / "run"
    out = depthnet("train", *TWO_STEPS, f"hydra.run.dir={run_dir}", cwd=elsewhere)
    assert out.returncode == 0, out.stderr[-3000:]
    for rel in (
        "checkpoints/last.pt",
        "checkpoints/best.pt",
        "metrics.json",
        ".hydra/config.yaml",
        "train.log",
    ):
        assert (run_dir / rel).exists(), rel
    hydra_cfg = yaml.safe_load((run_dir / ".hydra" / "hydra.yaml").read_text())["hydra"]
    assert hydra_cfg["job"]["name"] == "train"  # as python train.py: train.log, not cli.log
    sources = {s["provider"]: s["path"] for s in hydra_cfg["runtime"]["config_sources"]}
    assert Path(sources["main"]) == ROOT / "configs"  # a source checkout runs its own configs
    assert hydra_cfg["runtime"]["cwd"] == str(elsewhere)
    assert not any(elsewhere.iterdir())  # nothing outside hydra.run.dir


@pytest.mark.slow
def test_evaluate_writes_into_the_hydra_run_dir(tmp_path):
    import torch

    from depthnet.checkpoint import model_checkpoint, save_checkpoint
    from depthnet.models import build_model

    torch.manual_seed(0)
    ckpt = tmp_path / "b0.pt"
    save_checkpoint(ckpt, model_checkpoint(build_model("depthnet_b0").eval()))
    run_dir = tmp_path / "eval"
    out = depthnet(
        "evaluate",
        f"ckpt_path={ckpt}",
        "data=synthetic",
        "data.height=64",
        "data.width=96",
        "data.num_test=2",
        "eval.figures=false",
        f"hydra.run.dir={run_dir}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((run_dir / "results.json").read_text())
    assert result["protocol"]["num_images"] == 2 and result["model"] == "depthnet_b0"
    assert (run_dir / "evaluate.log").exists() and (run_dir / ".hydra" / "config.yaml").exists()


@pytest.mark.parametrize(
    ("name", "blocked", "extra", "args"),
    [
        ("train", "torch", "train", ["experiment=quickstart"]),
        ("evaluate", "torch", "train", ["ckpt_path=x.pt"]),
        ("export", "hydra", "export", ["ckpt_path=x.pt"]),
        ("prepare-nyu", "torch", "train", ["--labeled", "a.mat", "--splits", "b.mat", "--out", "o"]),
    ],
)
def test_missing_extra_names_it_and_exits_2(name, blocked, extra, args, tmp_path):
    assert extra in COMMANDS[name].extras and blocked in EXTRAS[extra]
    out = without({blocked}, CLI_MAIN, name, *args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-3000:]
    assert f"depthnet {name} needs the [{extra}] extra: pip install 'depthnet[{extra}]'" in out.stderr
    assert "Traceback" not in out.stderr
    assert not any(tmp_path.iterdir()), "a run folder was made before the check"


def test_missing_extra_through_the_train_py_wrapper(tmp_path):
    code = f"import runpy; sys.argv = ['train.py', 'experiment=quickstart']; runpy.run_path({str(ROOT / 'train.py')!r}, run_name='__main__')"
    out = without({"torch"}, code, cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-3000:]
    assert "depthnet train needs the [train] extra: pip install 'depthnet[train]'" in out.stderr
    assert "Traceback" not in out.stderr


def test_hydra_help_without_hydra_still_prints_the_usage(tmp_path):
    out = without({"hydra"}, CLI_MAIN, "train", "--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "usage: depthnet train" in out.stdout and "needs the [train] extra" in out.stdout


@pytest.mark.slow
def test_missing_extra_inside_the_run_exits_2(tmp_path):
    """tensorboard is imported only once training starts (the run logger): still the extra's message."""
    out = without(
        {"tensorboard"}, CLI_MAIN, "train", *TWO_STEPS, f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path
    )
    assert out.returncode == 2, out.stderr[-3000:]
    assert "depthnet train needs the [train] extra: pip install 'depthnet[train]'" in out.stderr
    assert "no module named 'tensorboard'" in out.stderr and "Traceback" not in out.stderr


def test_project_modules_missing_are_not_blamed_on_an_extra(tmp_path):
    out = without({"depthnet.training"}, CLI_MAIN, "train", "experiment=quickstart", cwd=tmp_path)
    assert out.returncode != 0 and "extra" not in out.stderr and "ModuleNotFoundError" in out.stderr


def test_import_depthnet_and_the_cli_load_no_optional_dependency(tmp_path):
    code = "import depthnet, depthnet.cli; print(sorted(m for m in ('torch', 'hydra', 'omegaconf', 'cv2', 'onnxruntime') if m in sys.modules))"
    out = without(set(), code, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_calibrate_and_tables_dispatch(tmp_path):
    calib = tmp_path / "calib.yaml"
    out = depthnet("calibrate", "preset", "paper", "--out", str(calib), cwd=tmp_path)
    assert out.returncode == 0 and calib.is_file(), out.stderr
    bad = depthnet("tables", str(tmp_path / "missing.json"), "--out", str(tmp_path / "t"), cwd=tmp_path)
    assert bad.returncode == 2 and "error:" in bad.stderr


def test_prepare_nyu_dispatch_reports_bad_input(tmp_path):
    out = depthnet(
        "prepare-nyu",
        "--labeled",
        str(tmp_path / "missing.mat"),
        "--splits",
        str(tmp_path / "s.mat"),
        "--out",
        str(tmp_path / "o"),
        "--quiet",
        cwd=tmp_path,
    )
    assert out.returncode == 2 and "not found" in out.stderr


def test_python_m_depthnet_cli_is_the_same_entry_point(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "depthnet.cli", "--help"],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0 and "commands:" in out.stdout
