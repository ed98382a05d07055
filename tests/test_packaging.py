"""Packaging (pyproject.toml): the wheel ships the package and configs/ as depthnet.configs, the
extras agree with the command line, and the ``depthnet`` console script trains from another
directory after a wheel install and after an editable install; a base-only install from the
package index runs without torch.

The wheel and editable venvs reuse this interpreter's installed dependencies through a .pth
file (nothing downloaded); only the base-only test installs from the package index.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

import pytest
import yaml
from train_utils import TINY

import depthnet
from depthnet.cli import COMMANDS, EXTRAS

ROOT = Path(__file__).resolve().parents[1]
_DEPLOY = importlib.util.find_spec("depthnet.station")
#: depthnet.station of this checkout (a shared venv's editable install of another checkout can resolve it elsewhere)
HAS_DEPLOY = _DEPLOY is not None and any(
    Path(p).is_relative_to(ROOT) for p in _DEPLOY.submodule_search_locations or ()
)
BASE_DEPENDENCIES = {"numpy", "opencv-python-headless", "onnxruntime", "py-cpuinfo", "pyyaml", "tqdm"}
TWO_STEPS = [*TINY, "trainer.max_steps=2", "trainer.val_every_steps=null", "logger.image_every_steps=null"]
IGNORE = shutil.ignore_patterns(
    ".git",
    ".venv",
    "runs",
    "outputs",
    "multirun",
    "build",
    "dist",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    "*.onnx",
)


def clean_env() -> dict[str, str]:
    """The environment without anything that would import this tree instead of the install."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}


def sh(
    *cmd, cwd: Path | None = None, timeout: float = 600, check: bool = True
) -> subprocess.CompletedProcess:
    # never the repository as cwd: `python -c` would import its depthnet instead of the install
    out = subprocess.run(
        [str(c) for c in cmd],
        cwd=cwd or tempfile.gettempdir(),
        env=clean_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check:
        assert out.returncode == 0, f"{' '.join(map(str, cmd))}\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out


def source_copy(dest: Path) -> Path:
    """The repository without git, venvs and run outputs (builds write build/ and *.egg-info)."""
    shutil.copytree(ROOT, dest, ignore=IGNORE)
    return dest


def pip(python: Path, *args, timeout: float = 600, check: bool = True) -> subprocess.CompletedProcess:
    """This interpreter's pip acting on the environment of `python` (which needs no pip of its own)."""
    return sh(sys.executable, "-m", "pip", "--python", python, *args, timeout=timeout, check=check)


def new_venv(path: Path, reuse_dependencies: bool) -> Path:
    """A fresh venv; `reuse_dependencies`: it sees this interpreter's site-packages (a .pth file)."""
    sh(sys.executable, "-m", "venv", "--without-pip", path)
    python = path / "bin" / "python"
    if reuse_dependencies:
        site = Path(
            sh(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").stdout.strip()
        )
        paths = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
        (site / "project_dependencies.pth").write_text("".join(f"{p}\n" for p in paths))
    return python


def wheel_metadata(wheel: Path) -> tuple[list[str], str, str]:
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        return names, z.read(f"{info}/METADATA").decode(), z.read(f"{info}/entry_points.txt").decode()


def requirements(metadata: str) -> dict[str | None, set[str]]:
    """extra (None: base) -> the distribution names it requires."""
    out: dict[str | None, set[str]] = {}
    for line in metadata.splitlines():
        if not line.startswith("Requires-Dist:"):
            continue
        spec, _, marker = line.removeprefix("Requires-Dist:").partition(";")
        extra = re.search(r'extra == "([^"]+)"', marker)
        name = re.match(r"\s*([A-Za-z0-9_.-]+)(\[[^\]]*\])?", spec)
        out.setdefault(extra.group(1) if extra else None, set()).add(
            name.group(1).lower() + (name.group(2) or "")
        )
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = source_copy(tmp_path_factory.mktemp("wheel_src") / "depthnet")
    out = tmp_path_factory.mktemp("wheel")
    sh(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", src, "-w", out)
    (whl,) = out.glob("depthnet-*.whl")
    return whl


def test_wheel_ships_the_package_and_the_configs(wheel):
    names, metadata, entry_points = wheel_metadata(wheel)
    for rel in (
        "train.yaml",
        "eval.yaml",
        "export.yaml",
        "experiment/quickstart.yaml",
        "model/depthnet_b0.yaml",
    ):
        assert f"depthnet/configs/{rel}" in names, rel
    # every config and every module of the tree: pyproject's explicit package list is complete
    for f in (ROOT / "configs").rglob("*.yaml"):
        assert f"depthnet/configs/{f.relative_to(ROOT / 'configs').as_posix()}" in names, f
    for f in (ROOT / "depthnet").rglob("*.py"):
        assert f.relative_to(ROOT).as_posix() in names, (
            f"{f} not in the wheel: add its package to pyproject.toml"
        )
    assert "depthnet = depthnet.cli:main" in entry_points
    assert f"\nVersion: {depthnet.__version__}\n" in metadata
    assert not any(n.startswith(("tests/", "configs/", "scripts/")) for n in names)


def test_extras_match_the_command_line(wheel):
    reqs = requirements(wheel_metadata(wheel)[1])
    assert reqs[None] == BASE_DEPENDENCIES  # what the ONNX ground station needs, no torch
    assert reqs["all"] == {"depthnet[drone,export,openvino,plots,train,view]"}
    assert {"pytest", "transformers", "ruff", "websockets"} <= reqs["dev"]
    providers = importlib.metadata.packages_distributions()
    for extra, modules in EXTRAS.items():
        listed = reqs[extra]
        with_dependencies = listed | {
            re.match(r"[A-Za-z0-9_.-]+", r).group(0).lower()
            for d in listed
            for r in (importlib.metadata.requires(d) or [])
            if "extra ==" not in r
        }
        for module in modules:
            dists = {d.lower() for d in providers.get(module, [])}
            assert dists & with_dependencies, f"[{extra}] does not install {module} ({dists})"
    for name, cmd in COMMANDS.items():
        assert set(cmd.extras) <= set(EXTRAS), name
    gpu = re.compile(r"cuda|nvidia|tensorrt|-gpu")
    assert not any(gpu.search(d) for ds in reqs.values() for d in ds), reqs


def _train_with_console_script(venv_python: Path, tmp_path: Path) -> dict:
    """``depthnet train`` (the venv's console script) from an empty directory; the run's hydra.yaml."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run_dir = tmp_path / "run"
    depthnet_cmd = venv_python.parent / "depthnet"
    sh(depthnet_cmd, "--help", cwd=elsewhere)
    sh(depthnet_cmd, "train", *TWO_STEPS, f"hydra.run.dir={run_dir}", cwd=elsewhere, timeout=300)
    assert (run_dir / "checkpoints" / "last.pt").is_file() and (run_dir / "train.log").is_file()
    assert not any(elsewhere.iterdir())
    return yaml.safe_load((run_dir / ".hydra" / "hydra.yaml").read_text())["hydra"]


def _imported_from(venv_python: Path, module: str) -> Path:
    return Path(sh(venv_python, "-c", f"import {module}; print({module}.__file__)").stdout.strip())


@pytest.mark.slow
def test_wheel_install_trains_from_another_directory(wheel, tmp_path):
    venv = tmp_path / "venv"
    python = new_venv(venv, reuse_dependencies=True)
    pip(python, "install", "-q", "--no-deps", "--ignore-installed", wheel)
    package = _imported_from(python, "depthnet").parent
    assert package.is_relative_to(venv)
    hydra_cfg = _train_with_console_script(python, tmp_path)
    sources = {s["provider"]: s["path"] for s in hydra_cfg["runtime"]["config_sources"]}
    assert Path(sources["main"]) == package / "configs"  # the configs inside the wheel
    assert hydra_cfg["job"]["name"] == "train"


@pytest.mark.slow
def test_editable_install_trains_from_another_directory(tmp_path):
    src = source_copy(tmp_path / "src")
    python = new_venv(tmp_path / "venv", reuse_dependencies=True)
    pip(python, "install", "-q", "--no-deps", "--ignore-installed", "--no-build-isolation", "-e", src)
    assert _imported_from(python, "depthnet") == src / "depthnet" / "__init__.py"
    hydra_cfg = _train_with_console_script(python, tmp_path)
    sources = {s["provider"]: s["path"] for s in hydra_cfg["runtime"]["config_sources"]}
    assert Path(sources["main"]) == src / "configs"


@pytest.fixture(scope="module")
def base_venv(tmp_path_factory) -> Path:
    """``pip install <repo>`` into a venv without this interpreter's packages: the base
    dependencies (and the build backend) come from the package index."""
    tmp = tmp_path_factory.mktemp("base")
    probe = sh(
        sys.executable, "-m", "pip", "download", "-q", "--no-deps", "-d", tmp / "probe", "tqdm", check=False
    )
    if probe.returncode != 0:
        pytest.skip(f"the package index is not reachable (pip download tqdm failed): {probe.stderr[-500:]}")
    src = source_copy(tmp / "src")
    python = new_venv(tmp / "venv", reuse_dependencies=False)
    pip(python, "install", "-q", src, timeout=900)
    return python


@pytest.mark.slow
def test_base_install_has_no_torch_and_names_the_extras(base_venv, tmp_path):
    no_torch = sh(base_venv, "-c", "import torch", check=False)
    assert no_torch.returncode != 0 and "No module named 'torch'" in no_torch.stderr
    sh(base_venv, "-c", "import depthnet, depthnet.cli, numpy, cv2, onnxruntime, yaml, tqdm")
    if HAS_DEPLOY:
        sh(base_venv, "-c", "import depthnet, depthnet.runtime, depthnet.station, depthnet.follow")
    cli = base_venv.parent / "depthnet"
    assert "ground-station" in sh(cli, "--help", cwd=tmp_path).stdout
    for name, extra in (("train", "train"), ("evaluate", "train"), ("export", "export")):
        out = sh(cli, name, "ckpt_path=x.pt", cwd=tmp_path, check=False)
        assert out.returncode == 2, out.stderr
        assert f"depthnet {name} needs the [{extra}] extra: pip install 'depthnet[{extra}]'" in out.stderr
        assert "Traceback" not in out.stderr
    sh(cli, "calibrate", "preset", "paper", "--out", tmp_path / "calib.yaml", cwd=tmp_path)
    assert (tmp_path / "calib.yaml").is_file()
    assert not any(p.name in ("runs", "outputs") for p in tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.skipif(not HAS_DEPLOY, reason="depthnet.station not in this tree")
def test_base_install_runs_the_ground_station_on_an_onnx_model(base_venv, tmp_path):
    import cv2
    import numpy as np
    import torch
    from hydra import compose, initialize_config_dir

    from depthnet.checkpoint import model_checkpoint, save_checkpoint
    from depthnet.export.exporter import run_export
    from depthnet.models import build_model

    torch.manual_seed(0)
    ckpt = tmp_path / "b0.pt"
    save_checkpoint(ckpt, model_checkpoint(build_model("depthnet_b0").eval()))
    model = tmp_path / "b0.onnx"
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(
            "export",
            overrides=[
                f"ckpt_path={ckpt}",
                f"output={model}",
                "embed_preprocessing=true",
                "parity.sizes=[[64,96]]",
            ],
        )
    run_export(cfg)
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        cv2.imwrite(str(frames / f"{i:03d}.png"), rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    out = tmp_path / "gs.jsonl"
    cli = base_venv.parent / "depthnet"
    sh(
        cli,
        "ground-station",
        "--model",
        model,
        "--source",
        frames,
        "--max-frames",
        2,
        "--out",
        out,
        cwd=tmp_path,
    )
    assert len(out.read_text().splitlines()) == 2
