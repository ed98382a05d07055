"""The ``depthnet`` command line: one entry point for training, evaluation, export, the ground
station and the small tools.

    depthnet train experiment=quickstart [key=value ...]          hydra, configs/train.yaml
    depthnet evaluate ckpt_path=CKPT [key=value ...]               hydra, configs/eval.yaml
    depthnet export ckpt_path=CKPT output=model.onnx [key=value]   hydra, configs/export.yaml
    depthnet ground-station --model model.onnx --source SRC [...]
    depthnet calibrate fit --pairs pairs.csv [--robust] [--out calib.yaml]
    depthnet prepare-nyu --labeled LABELED.mat --splits splits.mat --out DIR
    depthnet tables RUN/results.json ... --out DIR
    depthnet info [--json]                                        CPU features, the auto choice, versions

Each subcommand imports its implementation only when it runs, so ``depthnet --help`` and the
ground station need only the base install (numpy, OpenCV, ONNX Runtime); a subcommand whose
optional dependency is missing names the pip extra to install and exits 2.

The hydra subcommands run ``hydra.main`` on the configs shipped in the package (`config_dir`:
depthnet/configs in a wheel, the repository's ``configs/`` in a checkout) with the rest of the
command line, so
``key=value`` overrides, ``hydra.run.dir=DIR``, ``--cfg job``, hydra's ``--help`` and the run
folder's ``.hydra/`` behave as they do for ``python train.py``: train.py, evaluate.py,
export/onnx_export.py and data/prepare_nyu.py are wrappers of `train_main`, `evaluate_main`,
`export_main` and `prepare_nyu_main`.

Hydra writes ``RUN/.hydra/`` before the task runs, so the launcher looks at the overrides first
(`precheck`): ``depthnet train ... hydra.run.dir=RUN`` into a RUN that holds a run (without
``resume=`` of its own last.pt or ``overwrite=true``), or that another training holds locked, is
refused with exit status 2 before hydra starts (`depthnet.training.rundir`). A training into a
RUN that already has ``.hydra/`` gets hydra's files in ``.hydra.pending/``, moved into ``.hydra/``
only once the run has started, so a refused resume leaves them as they were; evaluation or a
simulation into a training run's folder writes its hydra files to ``.hydra-<job>/``.

This module imports nothing beyond the standard library at import time.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import os
import shutil
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthnet import __version__, hydra_checks
from depthnet.errors import error_line
from depthnet.training import rundir

#: pip extra -> the top-level modules it provides (pyproject.toml's optional-dependencies;
#: tests/test_packaging.py checks the two agree). A missing one of these names its extra.
EXTRAS: dict[str, tuple[str, ...]] = {
    "train": ("torch", "hydra", "omegaconf", "tensorboard", "h5py", "scipy", "safetensors"),
    "export": ("torch", "hydra", "omegaconf", "onnx", "onnxscript", "safetensors"),
    "openvino": ("openvino", "nncf"),
    "plots": ("matplotlib",),
    "drone": ("pymavlink", "av"),
    "view": ("foxglove", "mcap", "mcap_ros2"),
}

_PACKAGE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Command:
    """One subcommand.

    ``target`` is ``"module:function"``, imported when the command runs. Without ``config`` it
    is an argparse main, ``function(argv) -> int``; with ``config`` (a hydra config name of
    configs/) it takes the composed config, and ``glue(function, cfg)``, when given, calls it
    (defaults that need the hydra run, exit codes for its errors). ``extras`` are the pip
    extras whose modules it may import, the first that provides a missing module is named.
    ``job`` is the hydra job name (the ``<job>.log`` file, ``hydra.job.name``), the stem of the
    task's wrapper script (``onnx_export`` for ``export/onnx_export.py``).
    """

    help: str
    target: str
    extras: tuple[str, ...] = ()
    config: str | None = None
    job: str | None = None
    example: str = ""
    glue: Callable[[Callable[[Any], Any], Any], Any] | None = None


class MissingExtra(Exception):
    """A subcommand needs a module that only a pip extra installs."""

    def __init__(self, command: str, extra: str, module: str) -> None:
        self.command, self.extra, self.module = command, extra, module
        super().__init__(
            f"depthnet {command} needs the [{extra}] extra: pip install 'depthnet[{extra}]' "
            f"(no module named {module!r})"
        )


# ---------------------------------------------------------------------------- glue


def _train(train: Callable[..., Any], cfg: Any) -> None:
    """Hydra files staged in `STAGED_SUBDIR` (see `precheck`) replace ``.hydra/``'s once the run
    has started, and are dropped if it never does (a bad config, a refused run dir: the error
    boundary, `run`, reports them)."""
    from hydra.core.hydra_config import HydraConfig

    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    staged = run_dir / STAGED_SUBDIR if hydra_cfg.output_subdir == STAGED_SUBDIR else None

    def promote() -> None:
        if staged is not None and staged.is_dir():
            final = run_dir / ".hydra"
            final.mkdir(exist_ok=True)
            for f in staged.iterdir():
                os.replace(f, final / f.name)
            staged.rmdir()

    try:
        train(cfg, on_start=promote)
    finally:
        if staged is not None and staged.is_dir():
            shutil.rmtree(staged, ignore_errors=True)


def _simulate(simulate: Callable[[Any], Any], cfg: Any) -> None:
    """Exit 130 on Ctrl-C / SIGTERM (the record, if any, is finished); a bad scenario, target,
    view address or record path is a ValueError before the run, reported by the error boundary."""
    try:
        simulate(cfg)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        raise SystemExit(130) from None


def _evaluate(evaluate: Callable[[Any], Any], cfg: Any) -> None:
    """eval.out_dir defaults to the hydra run folder."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    if cfg.eval.out_dir is None:
        with open_dict(cfg):
            cfg.eval.out_dir = HydraConfig.get().runtime.output_dir
    evaluate(cfg)


def _export(run_export: Callable[[Any], Any], cfg: Any) -> None:
    """Exit 1 when the parity check fails, 3 when the exporter or onnx.checker fails (no model
    is written); a bad checkpoint, config, input or provider is the error boundary's exit 2."""
    from depthnet.errors import ExportError, ParityError

    try:
        run_export(cfg)
    except ParityError as e:
        print(error_line("depthnet export", e), file=sys.stderr)
        raise SystemExit(1) from None
    except ExportError as e:
        print(error_line("depthnet export", e), file=sys.stderr)
        raise SystemExit(3) from None


def _prepare_nyu(argv: Sequence[str] | None = None) -> int:
    """Extract the official NYU Depth V2 795/654 split into the BTS layout.

    Writes DIR/{train,test}/<sceneType>/rgb_%05d.<ext> + sync_depth_%05d.png (uint16 mm) and the
    BTS list files DIR/nyu_train.txt, DIR/nyu_test.txt. Reruns skip finished files. The logic is
    `depthnet.data.prepare.prepare_nyu`.
    """
    p = argparse.ArgumentParser(
        prog="depthnet prepare-nyu", description=(_prepare_nyu.__doc__ or "").split("\n\n")[0]
    )
    p.add_argument("--labeled", required=True, help="nyu_depth_v2_labeled.mat (MATLAB v7.3 / HDF5)")
    p.add_argument("--splits", required=True, help="splits.mat (MATLAB v5, trainNdxs / testNdxs)")
    p.add_argument("--out", required=True, help="output folder, e.g. <nyu root>/official_splits")
    p.add_argument(
        "--depth",
        choices=("raw", "filled"),
        default="raw",
        help="raw = rawDepths (holes 0, the standard test ground truth; default), filled = in-painted depths",
    )
    p.add_argument(
        "--rgb", choices=("jpg", "png"), default="jpg", help="RGB file format (default jpg, as BTS)"
    )
    p.add_argument(
        "--border", type=int, default=0, help="black out this many RGB edge pixels (BTS uses 7; default 0)"
    )
    p.add_argument("--overwrite", action="store_true", help="rewrite existing files (default: skip them)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)

    if args.border < 0:
        p.error(f"argument --border: must be >= 0, got {args.border}")
    from depthnet.data.prepare import prepare_nyu

    summary = prepare_nyu(  # a DataError (a bad file, an unwritable --out) is the boundary's exit 2
        args.labeled,
        args.splits,
        args.out,
        depth=args.depth,
        rgb_ext=args.rgb,
        border=args.border,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(
        f"NYU official split in {summary['out']}: {summary['train']} train + {summary['test']} test pairs "
        f"({summary['written']} written, {summary['skipped']} already there)"
    )
    return 0


# ---------------------------------------------------------------------------- the commands


def _sim_vehicle(argv: Sequence[str] | None = None) -> int:
    from depthnet.sim.vehicle_cli import main

    return main(None if argv is None else list(argv), configs=config_dir())


COMMANDS: dict[str, Command] = {
    "train": Command(
        "train a depth network (hydra: experiment=quickstart, key=value overrides)",
        "depthnet.training.loop:main",
        ("train",),
        config="train",
        job="train",
        example="depthnet train experiment=quickstart trainer.max_steps=2 hydra.run.dir=runs/try",
        glue=_train,
    ),
    "evaluate": Command(
        "evaluate checkpoints with the NYU protocol: tables, figures, read-outs (hydra)",
        "depthnet.evaluation:evaluate",
        ("train", "plots"),
        config="eval",
        job="evaluate",
        example="depthnet evaluate ckpt_path=RUN/checkpoints/best.pt data=synthetic",
        glue=_evaluate,
    ),
    "export": Command(
        "export a checkpoint to ONNX (parity-checked, reduced-precision variants) or format=pretrained (hydra)",
        "depthnet.export.exporter:run_export",
        ("export", "openvino"),
        config="export",
        job="onnx_export",
        example="depthnet export ckpt_path=RUN/checkpoints/best.pt output=model.onnx embed_preprocessing=true",
        glue=_export,
    ),
    "ground-station": Command(
        "depth and box distances from an exported model on a video, camera or image folder",
        "depthnet.station.cli:main",
        ("train", "openvino"),
    ),
    "calibrate": Command(
        "fit or write the linear distance correction D_c = c_o + c_s * D", "depthnet.calibration:main"
    ),
    "prepare-nyu": Command(
        "extract the official NYU Depth V2 split into the BTS layout", "depthnet.cli:_prepare_nyu", ("train",)
    ),
    "tables": Command(
        "one comparison table (md, csv, tex) from several results.json", "depthnet.tables:main", ("train",)
    ),
    "predict": Command(
        "depth maps, colour maps and point clouds for images, folders, globs and videos",
        "depthnet.predict.images:main",
        ("train",),
    ),
    "quantize": Command(
        "int8 variants of an exported model with NNCF (OpenVINO), their error against fp32 measured",
        "depthnet.export.nncf_quant:main",
        ("openvino",),
    ),
    "info": Command(
        "this CPU's features, what backend/precision auto picks on it, the runtimes' versions",
        "depthnet.info:main",
    ),
    "simulate": Command(
        "closed-loop simulation of the pedestrian-following drone (hydra: sim=paper|walking|...)",
        "depthnet.sim.cli:main",
        ("train", "plots"),
        config="simulate",
        job="simulate",
        example="depthnet simulate sim=walking depth=oracle hydra.run.dir=runs/sim",
        glue=_simulate,
    ),
    "sim-vehicle": Command(
        "the simulator as a MAVLink vehicle on loopback (camera over MJPEG, boxes over UDP) for the ground station",
        "depthnet.cli:_sim_vehicle",
        ("drone", "train"),
    ),
    "replay": Command(
        "re-run tracker, read-out and controller on a flight record (.mcap) and compare the commands",
        "depthnet.record.replay:main",
        ("view",),
    ),
}


# ---------------------------------------------------------------------------- running


@contextlib.contextmanager
def _extras_guard(name: str) -> Iterator[None]:
    """A ModuleNotFoundError for a module an extra of `name` provides becomes MissingExtra;
    any other (a project module, a base dependency) propagates as it is."""
    try:
        yield
    except ModuleNotFoundError as exc:
        module = (exc.name or "").split(".")[0]
        extra = next((e for e in COMMANDS[name].extras if module in EXTRAS[e]), None)
        if extra is None:
            raise
        raise MissingExtra(name, extra, module) from exc


def _load(target: str) -> Callable[..., Any]:
    module, _, function = target.partition(":")
    return getattr(importlib.import_module(module), function)


def config_dir() -> Path:
    """configs/: the copy shipped inside the package (depthnet/configs, pyproject.toml's
    package-dir) in an installed wheel, else the checkout's top-level configs/ (an editable
    install or PYTHONPATH: a worktree runs its own configs)."""
    for configs in (_PACKAGE / "configs", _PACKAGE.parent / "configs"):
        if (configs / "train.yaml").is_file():
            return configs
    raise FileNotFoundError(f"no configs/ next to {_PACKAGE}: reinstall depthnet")


def config_groups(config: str) -> dict[str, list[str]]:
    """Config groups of `config`'s defaults list -> their options (the yaml files of configs/GROUP)."""
    import yaml

    root = config_dir()
    defaults = yaml.safe_load((root / f"{config}.yaml").read_text()).get("defaults", [])
    groups: dict[str, list[str]] = {}
    for entry in defaults:
        if not isinstance(entry, dict):
            continue
        for key in entry:
            group = str(key).removeprefix("override ").strip()
            if group.startswith("hydra/") or not root.joinpath(group).is_dir():
                continue
            groups[group] = sorted(
                f.name.removesuffix(".yaml")
                for f in root.joinpath(group).iterdir()
                if f.name.endswith(".yaml")
            )
    return groups


def hydra_usage(name: str) -> str:
    """The short usage of a hydra subcommand: example, config groups, keys, hydra's options."""
    cmd = COMMANDS[name]
    lines = [
        f"usage: depthnet {name} [group=option] [key=value ...] [hydra options]",
        "",
        f"{cmd.help[0].upper()}{cmd.help[1:]}; config: configs/{cmd.config}.yaml.",
        f"example: {cmd.example}",
        "",
        "config groups (group=option):",
    ]
    lines += [f"  {group:<11} {', '.join(options)}" for group, options in config_groups(cmd.config).items()]
    lines += [
        "keys: any key of the composed config, e.g. seed=1; add one that is not there with +key=value",
        f"  depthnet {name} [overrides] --cfg job     print the composed config and exit",
        "hydra: hydra.run.dir=DIR (the run folder), --cfg job|hydra|all, --resolve, --info, --hydra-help",
    ]
    return "\n".join(lines)


#: where a training's hydra files wait until the run has started (`precheck`, `_train`)
STAGED_SUBDIR = ".hydra.pending"
#: hydra options after which no task runs (or hydra.run.dir is not the run folder)
_NO_RUN_OPTIONS = hydra_checks.NO_RUN_OPTIONS
#: when this process started its command (which files of a run folder this run wrote)
_STARTED = 0.0
_SWEEP_OPTIONS = ("-m", "--multirun")


def override(argv: Sequence[str], key: str) -> str | None:
    """The value of the last ``key=value`` (``+key=`` / ``++key=``) among hydra's overrides,
    unquoted; None when it is not there."""
    value = None
    for arg in argv:
        name, eq, v = arg.lstrip("+").partition("=")
        if eq and name == key:
            value = v.strip().strip("'\"")
    return value


def precheck(name: str, argv: list[str]) -> tuple[str | None, list[str]]:
    """Before hydra runs: ``(error, extra overrides)``. For a training with ``hydra.run.dir=RUN``
    the error refuses a RUN locked by a live training (checked on rank 0 only: torchrun's rank 0
    takes the lock) or holding a run that this is not the resume of (`rundir.check_new_run`);
    the extra overrides send hydra's files elsewhere (the module docstring)."""
    run_dir = override(argv, "hydra.run.dir")
    no_run = any(a.split("=")[0] in _NO_RUN_OPTIONS + _SWEEP_OPTIONS for a in argv)
    if run_dir is None or no_run or override(argv, "hydra.output_subdir") is not None:
        return None, []
    cmd = COMMANDS[name]
    if name != "train":
        own = f"hydra.output_subdir=.hydra-{cmd.job or name}"
        return None, [own] if rundir.is_training_run(run_dir) else []
    rank0 = os.environ.get("RANK", "0") == "0"
    holder = rundir.lock_holder(run_dir) if rank0 else None
    if holder is not None:
        return rundir.locked_message(run_dir, holder), []
    resume = override(argv, "resume")
    overwrite = (override(argv, "overwrite") or "").lower() == "true"
    try:
        rundir.check_new_run(run_dir, None if resume in (None, "", "null") else resume, overwrite)
    except rundir.RunDirError as e:
        return str(e), []
    if not Path(run_dir, ".hydra").exists():
        return None, []
    return None, [f"hydra.output_subdir={STAGED_SUBDIR if rank0 else 'null'}"]


def _run_hydra(name: str, argv: list[str], debug: bool = False) -> int:
    cmd = COMMANDS[name]
    error, extra = precheck(name, argv)
    if error is not None:
        print(error_line(f"depthnet {name}", error), file=sys.stderr)
        return 2
    argv = [*argv, *extra]
    wants_help = any(a in ("-h", "--help") for a in argv)
    if wants_help:
        print(hydra_usage(name))
        print(f"\nhydra's help for depthnet {name}:\n")
        sys.stdout.flush()
    with _extras_guard(name):
        import hydra

        function = None if wants_help else _load(cmd.target)  # before hydra makes a run folder
        if not wants_help:  # unknown keys and groups, a required key left out: before any file
            error = hydra_checks.compose_check(config_dir(), cmd.config, cmd.job or name, cmd.example, argv)
            if error is not None:
                print(error_line(f"depthnet {name}", error), file=sys.stderr)
                return 2

    def task(cfg: Any) -> None:
        # hydra reports an exception of the task as a failed job (exit 1) with a short traceback:
        # the boundary reports it here instead, and SystemExit passes through hydra
        from hydra.core.hydra_config import HydraConfig

        run_dir = Path(HydraConfig.get().runtime.output_dir)
        try:
            with _extras_guard(name):
                if cmd.glue is not None:
                    cmd.glue(function, cfg)
                else:
                    function(cfg)
        except MissingExtra as exc:
            print(exc, file=sys.stderr)
            raise SystemExit(2) from None
        except Exception as exc:
            status = report(name, exc, debug)
            if status == 2 and hydra_checks.hydra_files(run_dir, cmd.job or name, _STARTED):
                shutil.rmtree(run_dir, ignore_errors=True)  # a refused run leaves no folder behind
            raise SystemExit(status) from None

    task.__module__ = cmd.job or name  # hydra names the job after it: python train.py gave "train"
    hydra_main = hydra.main(version_base="1.3", config_path=str(config_dir()), config_name=cmd.config)(task)
    saved = sys.argv
    sys.argv = [f"depthnet {name}", *argv]  # hydra parses sys.argv
    try:
        hydra_main()
    finally:
        sys.argv = saved
    return 0


def report(name: str, exc: BaseException, debug: bool = False) -> int:
    """The error boundary of every subcommand: bad input (`depthnet.errors.user_message`) is one
    line ``depthnet NAME: error: MESSAGE``, exit status 2; anything else is a bug: its
    traceback and a line saying so, exit status 1. With ``--debug`` both show the traceback."""
    import traceback

    from depthnet.errors import user_message

    message = user_message(exc)
    if debug or message is None:
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    if message is not None:
        print(error_line(f"depthnet {name}", message), file=sys.stderr)
        return 2
    print(
        f"depthnet {name}: internal error ({type(exc).__name__}): this is a bug in depthnet, not in the "
        "input; please report it with the command line and the traceback above",
        file=sys.stderr,
    )
    return 1


def run(name: str, argv: Sequence[str] | None = None, debug: bool = False) -> int:
    """Run subcommand `name` with `argv` (default: sys.argv[1:]) and give its exit status
    (hydra and argparse may also raise SystemExit), inside the error boundary (`report`):
    bad input exits 2 with one line naming it, ``--debug`` (anywhere in `argv`) shows the
    traceback. A missing optional dependency prints which extra to install and gives 2."""
    global _STARTED
    import time

    _STARTED = time.time()
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug or "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    cmd = COMMANDS[name]
    try:
        if cmd.config is not None:
            return _run_hydra(name, argv, debug)
        with _extras_guard(name):
            return int(_load(cmd.target)(argv) or 0)
    except MissingExtra as exc:
        if cmd.config is not None and any(a in ("-h", "--help") for a in argv):
            print(f"(hydra's help is not available: {exc})")
            return 0
        print(exc, file=sys.stderr)
        return 2
    except Exception as exc:
        return report(name, exc, debug)


def train_main(argv: Sequence[str] | None = None) -> int:
    """``python train.py [overrides]``: ``depthnet train``."""
    return run("train", argv)


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """``python evaluate.py [overrides]``: ``depthnet evaluate``."""
    return run("evaluate", argv)


def export_main(argv: Sequence[str] | None = None) -> int:
    """``python export/onnx_export.py [overrides]``: ``depthnet export``."""
    return run("export", argv)


def prepare_nyu_main(argv: Sequence[str] | None = None) -> int:
    """``python data/prepare_nyu.py ...``: ``depthnet prepare-nyu``."""
    return run("prepare-nyu", argv)


def overview() -> str:
    """``depthnet --help``."""

    width = max(map(len, COMMANDS)) + 2
    lines = [
        "usage: depthnet COMMAND [ARGS ...]",
        "",
        f"depthnet {__version__}: monocular depth estimation for robots and drones.",
        "",
        "commands:",
        *(f"  {name:<{width}}{cmd.help}" for name, cmd in COMMANDS.items()),
        "",
        "depthnet COMMAND --help describes one command; hydra commands take key=value overrides.",
        "depthnet [--debug] COMMAND ... [--debug]: show the traceback of an error too.",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """The console script ``depthnet``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = bool(argv) and argv[0] == "--debug"
    argv = argv[1:] if debug else argv
    if not argv:
        print(overview(), file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help"):
        print(overview())
        return 0
    if argv[0] == "--version":
        print(f"depthnet {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        close = difflib.get_close_matches(name, COMMANDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(f"depthnet: unknown command {name!r}{hint}; commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return run(name, rest, debug)


if __name__ == "__main__":
    raise SystemExit(main())
