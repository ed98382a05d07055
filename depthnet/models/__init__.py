"""One way to build a network: `build_model(name)` / `build_model_from_config(cfg)`.

Names (`list_models()`, the `MODELS` registry): ``depthnet_b0`` .. ``depthnet_b5`` (the network of [Part 2 §2.2]; ``depthnet_b4`` is the paper's network) and ``glpdepth_b0`` ..
``glpdepth_b5`` (the GLPDepth baseline, Kim et al. 2022). Decoders: the `DECODERS` registry.
Training, evaluation, export and the tests all build networks here. A trained network is saved
with ``model.save_pretrained(DIR)`` and read back with `from_pretrained` (`depthnet.models.hub`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from depthnet.models.config import MODELS, ModelConfig
from depthnet.models.decoders import DECODERS
from depthnet.models.hub import is_pretrained_dir
from depthnet.models.mit import load_mit_pretrained
from depthnet.models.network import DepthNetwork

__all__ = [
    "DECODERS",
    "MODELS",
    "ModelConfig",
    "DepthNetwork",
    "build_model",
    "build_model_from_config",
    "is_pretrained_dir",
    "model_config_for",
    "list_models",
    "count_parameters",
    "count_flops",
]


def list_models() -> list[str]:
    return list(MODELS)


def model_config_for(name: str, **overrides: Any) -> ModelConfig:
    """The `ModelConfig` of a registry name with field overrides (unknown fields are refused)."""
    if name not in MODELS:
        raise ValueError(f"unknown model name {name!r}; available: {', '.join(MODELS)}")
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    bad = set(overrides) - fields
    if bad:
        raise ValueError(
            f"build_model({name!r}): unknown override(s) {sorted(bad)}; ModelConfig fields: {sorted(fields)}"
        )
    return ModelConfig(**{**MODELS[name], **overrides})


def build_model_from_config(
    config: ModelConfig | dict[str, Any], pretrained: str | Path | None = None
) -> DepthNetwork:
    """Build the network described by `config`; `pretrained` is an encoder checkpoint
    (official SegFormer ``mit_b*.pth`` or HuggingFace ``nvidia/mit-b*``; a local path)."""
    if isinstance(config, dict):
        config = ModelConfig.from_dict(config)
    model = DepthNetwork(config)
    if pretrained is not None:
        path = Path(pretrained)
        if not path.exists():
            raise FileNotFoundError(f"pretrained encoder checkpoint not found: {path}")
        result = load_mit_pretrained(model.encoder, path)
        if result["missing"]:  # a wrong file would leave the encoder randomly initialised
            raise ValueError(
                f"pretrained encoder checkpoint {path}: {len(result['missing'])} of the {config.encoder} encoder's "
                f"{len(model.encoder.state_dict())} tensors are missing from it (first: {result['missing'][:5]}); "
                f"is it the official {config.encoder}.pth or a HuggingFace nvidia/mit-* checkpoint?"
            )
    return model


def build_model(name: str, pretrained: str | Path | None = None, **overrides: Any) -> DepthNetwork:
    """``build_model("depthnet_b4", pretrained="mit_b4.pth", max_depth=10.0)``."""
    return build_model_from_config(model_config_for(name, **overrides), pretrained=pretrained)


def count_parameters(model) -> int:
    return sum(p.numel() for p in model.parameters())


def count_flops(model, x) -> int:
    """FLOPs of ``model(x)`` (torch.utils.flop_counter), with the math attention kernel: the
    counter does not see inside the fused CPU SDPA kernel, which would drop the attention
    matmuls."""
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        model(x)
    return int(counter.get_total_flops())
