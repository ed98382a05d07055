"""The checks of a hydra subcommand's command line before hydra runs (depthnet/cli.py): the
overrides compose (`compose_check`), and which files of a run folder are hydra's own
(`hydra_files`, so that a refused run leaves no folder behind). Imports hydra only when called."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

#: hydra options after which no task runs (or hydra.run.dir is not the run folder)
NO_RUN_OPTIONS = ("-h", "--help", "--hydra-help", "-c", "--cfg", "-i", "--info", "-sc", "--shell-completion")
#: hydra options whose next argument is their value (`compose_check` skips both)
_VALUE_OPTIONS = ("-c", "--cfg", "-p", "--package")


def hydra_files(run_dir: Path, job: str, since: float) -> frozenset[str] | None:
    """The entries of `run_dir` when all of them are what hydra writes for a job (its ``.hydra*``
    folder and ``<job>.log``) and were written at or after `since` (this process), else None:
    a run refused before it wrote anything (`depthnet.cli`) removes such a folder."""
    try:
        entries = list(run_dir.iterdir())
    except OSError:
        return None
    mine = all(
        (e.name.startswith(".hydra") or e.name == f"{job}.log") and e.stat().st_mtime >= since - 1
        for e in entries
    )
    return frozenset(e.name for e in entries) if mine else None


def compose_check(config_dir: Path, config: str, job: str, example: str, argv: Sequence[str]) -> str | None:
    """Compose `config` (of `config_dir`) with the overrides of `argv` (hydra's compose API) before hydra
    runs: an unknown key or group option, a bad override or a required key left out gives the
    message naming it; None when the config composes (or `argv` is a sweep or names another
    config, which hydra checks itself)."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException, MissingConfigException, OverrideParseException

    overrides, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in _VALUE_OPTIONS:
            skip = True
        elif arg.startswith("-"):
            if arg not in ("--resolve",):
                return None  # -m, --config-dir, --info ...: hydra's own handling
        else:
            overrides.append(arg)
    try:
        with initialize_config_dir(str(config_dir), version_base="1.3", job_name=job):
            cfg = compose(config, overrides=overrides, return_hydra_config=True)
    except MissingConfigException as exc:
        return missing_config_message(str(exc), exc.options)
    except OverrideParseException as exc:
        return f"cannot parse the override {exc.override!r}: {_first_line(exc.message)}"
    except HydraException as exc:
        return _composition_message(exc, overrides)
    if any(a.split("=")[0] in NO_RUN_OPTIONS for a in argv):
        return None  # --cfg job prints the config even with a required key left out
    missing = [k for k in _missing_keys(cfg) if not k.startswith("hydra.")]
    if missing:
        example = f" (e.g. {example})" if example else ""
        verb = "is" if len(missing) == 1 else "are"
        return f"{', '.join(missing)} {verb} required: give {missing[0]}=VALUE{example}"
    return None


def _missing_keys(node, prefix: str = "") -> list[str]:
    """The ``???`` keys under `node`, without resolving interpolations (``${hydra:...}`` only
    resolves in the run)."""
    from omegaconf import DictConfig, OmegaConf

    keys = []
    for key in node.keys():
        if OmegaConf.is_missing(node, key):
            keys.append(f"{prefix}{key}")
            continue
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_interpolation():
            keys += _missing_keys(child, f"{prefix}{key}.")
    return keys


def _first_line(text: str) -> str:
    lines = [line.strip() for line in str(text).strip().splitlines() if line.strip()]
    return lines[0].rstrip(".") if lines else ""


def _composition_message(exc: BaseException, overrides: Sequence[str]) -> str:
    """``KEY=VALUE: ...`` for an override hydra could not apply (an unknown key, a value of the
    wrong type), naming the override as given."""
    text = str(exc)
    cause = _first_line(str(exc.__cause__)) if exc.__cause__ is not None else ""
    if "Could not override '" in text:
        key = text.split("Could not override '", 1)[1].split("'", 1)[0]
        given = next((o for o in overrides if o.lstrip("~+").split("=")[0] == key), key)
        if "not in struct" in cause:
            return f"{given}: no key {key!r} in the config (a new key is added with +{given})"
        return f"{given}: {cause or _first_line(text)}"
    return "; ".join(part for part in (_first_line(text), cause) if part)


def missing_config_message(text: str, options: Sequence[str] | None) -> str:
    """``group=option: no such option; options: ...`` from hydra's MissingConfigException."""
    first = text.strip().splitlines()[0] if text.strip() else text
    if "Could not find '" in first:
        wanted = first.split("Could not find '", 1)[1].split("'", 1)[0]
        group, _, option = wanted.rpartition("/")
        if group:
            known = f"; options: {', '.join(options)}" if options else ""
            return f"{group}={option}: no such option of config group {group!r}{known}"
    return first
