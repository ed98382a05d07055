"""State-dict helpers shared by checkpoints (`depthnet.checkpoint`) and saved models
(`depthnet.models.hub`): prefix stripping, unwrapping DDP / torch.compile, finiteness checks and
a strict load that lists every mismatch. A leaf: it imports torch and nothing of depthnet, so
`checkpoint` and `models` never import each other through it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch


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
