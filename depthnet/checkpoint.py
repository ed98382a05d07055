"""The one checkpoint format, written atomically and read by one loader.

A checkpoint is a dict readable with ``torch.load(weights_only=True)``:

    format          "depthnet-checkpoint"
    format_version  1
    version         depthnet package version that wrote it
    model           the plain model state dict (no ``module.`` / ``_orig_mod.`` prefixes)
    model_config    `ModelConfig.to_dict()`: rebuilds the network alone
    optimizer, scheduler, scaler, step, epoch, best_metric, config, rng ...  (training only)

Everything that rebuilds a network from a file (evaluation, export, the ground station)
goes through `load_model`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

import depthnet
from depthnet.models import ModelConfig, build_model_from_config

FORMAT = "depthnet-checkpoint"
FORMAT_VERSION = 1


def strip_prefixes(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Remove DDP (``module.``) and torch.compile (``_orig_mod.``) prefixes, at any depth."""
    out = {}
    for key, value in state_dict.items():
        parts = [p for p in key.split(".") if p not in ("module", "_orig_mod")]
        out[".".join(parts)] = value
    return out


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    """The plain network under DDP and/or torch.compile wrappers."""
    while True:
        if hasattr(model, "module") and isinstance(model.module, torch.nn.Module):
            model = model.module
        elif hasattr(model, "_orig_mod"):
            model = model._orig_mod
        else:
            return model


def save_checkpoint(path: str | Path, state: Mapping[str, Any]) -> Path:
    """Write `state` to `path` atomically (temporary file in the same folder + fsync + rename),
    so a process killed at any moment leaves either the old or the new file, never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the writer's format and version win over whatever a re-saved, loaded checkpoint carries
    payload = {**state, "format": FORMAT, "format_version": FORMAT_VERSION, "version": depthnet.__version__}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(
            tmp, 0o666 & ~umask
        )  # mkstemp's 0600 would hide the file from other users (a ground station)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:  # not every filesystem lets a directory be opened or synced
        pass
    return path


def is_onnx_file(path: str | Path) -> bool:
    """True for an ONNX model: a ``.onnx`` name, or a file that is neither a torch zip archive
    nor a pickle and starts like a serialised ONNX ModelProto (field 1, ``ir_version``: 0x08)."""
    path = Path(path)
    if path.suffix.lower() == ".onnx":
        return True
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError:
        return False
    return head[:1] == b"\x08" and not head.startswith(b"PK")


def nonfinite_tensors(state_dict: Mapping[str, Any]) -> list[tuple[str, int]]:
    """(name, count of NaN/inf values) of every floating-point tensor that holds any."""
    bad = []
    for name, value in state_dict.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            n = int((~torch.isfinite(value)).sum())
            if n:
                bad.append((name, n))
    return bad


def check_finite_weights(state_dict: Mapping[str, Any], source: str = "state dict") -> None:
    """ValueError naming the tensors with NaN/inf values: such a network outputs no usable depth
    (a diverged training run); refused before an export or a ground-station run."""
    bad = nonfinite_tensors(state_dict)
    if bad:
        tensors = sum(isinstance(v, torch.Tensor) and v.is_floating_point() for v in state_dict.values())
        shown = ", ".join(f"{name} ({n} values)" for name, n in bad[:5]) + (" ..." if len(bad) > 5 else "")
        raise ValueError(
            f"{source}: {len(bad)} of {tensors} weight tensors hold NaN or inf values ({shown}); the training "
            "that wrote it diverged: use an earlier checkpoint (e.g. checkpoints/best.pt)"
        )


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a depthnet checkpoint with ``weights_only=True``; clear errors for wrong files."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a checkpoint file (e.g. RUN/checkpoints/best.pt)")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"cannot read checkpoint {path}: the file is empty (0 bytes)")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # truncated file, pickle with arbitrary objects, not a torch file ...
        if is_onnx_file(path):
            raise ValueError(
                f"{path} is an ONNX model, not a depthnet checkpoint: run it directly (depthnet ground-station "
                "--model MODEL.onnx); exporting and evaluating take the checkpoint it came from "
                "(RUN/checkpoints/best.pt)"
            ) from e
        if "weights_only" in str(e):  # a whole pickle with objects beyond tensors: say which
            first = str(e).strip().splitlines()[0]
            raise ValueError(f"cannot read checkpoint {path}: {first}") from e
        # torch's own message (a zip directory not found, pop from empty list, an invalid load
        # key) says nothing a user can act on: the file is not a whole torch.save file
        raise ValueError(
            f"cannot read checkpoint {path} ({size} bytes): truncated, corrupt or not a PyTorch checkpoint "
            f"(torch.load: {type(e).__name__}); copy it again or use another checkpoint of the run"
        ) from e
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(
            f"{path} is not a depthnet checkpoint (no 'format': {FORMAT!r} entry). "
            "Encoder weights (mit_b*.pth, HF nvidia/mit-b*) are passed as model.pretrained=PATH instead."
        )
    if ckpt.get("format_version", 0) > FORMAT_VERSION:
        raise ValueError(
            f"{path}: checkpoint format_version {ckpt['format_version']} is newer than this depthnet ({FORMAT_VERSION})"
        )
    for key in ("model", "model_config"):
        if key not in ckpt:
            raise ValueError(f"{path}: checkpoint has no {key!r} entry")
    ckpt["model"] = strip_prefixes(ckpt["model"])
    return ckpt


def load_state_dict_checked(
    model: torch.nn.Module, state_dict: Mapping[str, torch.Tensor], source: str = "state dict"
) -> None:
    """``load_state_dict(strict=True)`` with an error that lists every missing, unexpected and
    shape-mismatched key (e.g. a checkpoint of another architecture)."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    mismatched = sorted(
        f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
        for k in set(own) & set(state_dict)
        if tuple(own[k].shape) != tuple(state_dict[k].shape)
    )
    if missing or unexpected or mismatched:

        def show(name: str, keys: list[str]) -> str:
            if not keys:
                return ""
            more = f" ... (+{len(keys) - 10} more)" if len(keys) > 10 else ""
            return f"\n  {name} ({len(keys)}): " + ", ".join(keys[:10]) + more

        raise ValueError(
            f"{source} does not match the network"
            + show("missing keys", missing)
            + show("unexpected keys", unexpected)
            + show("shape mismatches", mismatched)
        )
    model.load_state_dict(state_dict, strict=True)


def load_model(path: str | Path, map_location: str | torch.device = "cpu"):
    """Rebuild the network from a checkpoint alone; returns ``(model.eval(), checkpoint)``."""
    ckpt = load_checkpoint(path, map_location=map_location)
    try:
        config = ModelConfig.from_dict(dict(ckpt["model_config"]))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: invalid model_config: {e}") from e
    model = build_model_from_config(config)
    load_state_dict_checked(model, ckpt["model"], source=str(path))
    return model.to(map_location).eval(), ckpt


def model_checkpoint(model: torch.nn.Module, **extra: Any) -> dict[str, Any]:
    """The minimal state (model + model_config) of a network, for `save_checkpoint`."""
    net = unwrap_model(model)
    return {"model": strip_prefixes(net.state_dict()), "model_config": net.config.to_dict(), **extra}
