"""The one checkpoint format, written atomically and read by one loader.

A checkpoint is a dict readable with ``torch.load(weights_only=True)``:

    format          "depthnet-checkpoint"
    format_version  1
    version         depthnet package version that wrote it
    model           the plain model state dict (no ``module.`` / ``_orig_mod.`` prefixes)
    model_config    `ModelConfig.to_dict()`: rebuilds the network alone
    optimizer, scheduler, scaler, step, epoch, best_metric, config, rng ...  (training only)

Everything that rebuilds a network from a file (evaluation, export, the ground station)
goes through `depthnet.from_pretrained`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

import depthnet
from depthnet.files import write_atomic
from depthnet.state_dict import (  # noqa: F401 - re-exported for the callers of checkpoint
    check_finite_weights,
    load_state_dict_checked,
    nonfinite_tensors,
    strip_prefixes,
    unwrap_model,
)

FORMAT = "depthnet-checkpoint"
FORMAT_VERSION = 1


def save_checkpoint(path: str | Path, state: Mapping[str, Any]) -> Path:
    """Write `state` to `path` atomically (temporary file in the same folder + fsync + rename),
    so a process killed at any moment leaves either the old or the new file, never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the writer's format and version win over whatever a re-saved, loaded checkpoint carries
    payload = {**state, "format": FORMAT, "format_version": FORMAT_VERSION, "version": depthnet.__version__}
    write_atomic(path, lambda tmp: torch.save(payload, tmp), suffix=".tmp")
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
    with open(path, "rb") as f:
        magic = f.read(4)
    # torch.save writes a zip archive (b"PK\x03\x04"); the legacy format is a pickle (b"\x80")
    if not (magic.startswith(b"PK") or magic.startswith(b"\x80")) and not is_onnx_file(path):
        raise ValueError(
            f"cannot read checkpoint {path} ({size} bytes): not a PyTorch checkpoint (it starts with "
            f"{magic!r}, not a torch.save archive); give RUN/checkpoints/best.pt or an exported model"
        )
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


def model_checkpoint(model: torch.nn.Module, **extra: Any) -> dict[str, Any]:
    """The minimal state (model + model_config) of a network, for `save_checkpoint`."""
    net = unwrap_model(model)
    return {"model": strip_prefixes(net.state_dict()), "model_config": net.config.to_dict(), **extra}
