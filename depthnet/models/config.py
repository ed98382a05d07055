"""The typed model configuration saved inside every checkpoint (nanoGPT manner), and the
registry of named variants (timm manner).

A `ModelConfig` fully describes a network: `depthnet.models.build_model_from_config`
rebuilds it, so evaluation and export need nothing but the checkpoint. `MODELS` maps each
variant name to its `ModelConfig` fields; adding a variant is one line there, adding a decoder
one builder function and one line in `depthnet.models.decoders.DECODERS`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from depthnet.camera import MAX_DEPTH
from depthnet.models.decoders import DECODERS
from depthnet.models.mit import MIT_VARIANTS

#: ImageNet statistics the SegFormer MiT encoders were pretrained with (RGB order, [0, 1] input).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: Checkpoint fields no network reads: dropped when a checkpoint is loaded.
RETIRED_FIELDS = ("extra",)


@dataclass
class ModelConfig:
    """Everything needed to rebuild a network.

    arch: the decoder, a `DECODERS` name: ``"depthnet"`` (MiT + ASPP + SimpleGate decoder of
        [Part 2 §2.2]) or ``"glpdepth"`` (Kim et al., GLPDepth, 2022, the baseline).
    encoder: MiT variant, ``"mit_b0"`` .. ``"mit_b5"``.
    max_depth: the sigmoid output is multiplied by this (metres; 10 for NYU).
    decoder_channels: decoder width (GLPDepth uses 64).
    aspp_channels / aspp_rates: ASPP width and atrous rates (depthnet only).
    head_stride: where the depthnet head runs: 1 (the paper's) at the input resolution, after the
        last two x2 upsamplings; 4 on the stride-4 map, its 1-channel logits upsampled x4
        bilinearly before the sigmoid (the head's FLOPs / 16; the variant for small encoders,
        whose time the full-resolution head dominates: docs/runtime.md).
    drop_path_rate: stochastic depth of the encoder.
    input_mean / input_std: normalisation applied by `depthnet.inference` to [0, 1] RGB input.
    """

    arch: str = "depthnet"
    encoder: str = "mit_b4"
    max_depth: float = MAX_DEPTH
    decoder_channels: int = 64
    aspp_channels: int = 176
    aspp_rates: tuple[int, ...] = (2, 4, 6)
    head_stride: int = 1
    drop_path_rate: float = 0.1
    input_mean: tuple[float, float, float] = IMAGENET_MEAN
    input_std: tuple[float, float, float] = IMAGENET_STD
    color_order: str = "RGB"

    def __post_init__(self) -> None:
        if self.arch not in DECODERS:
            raise ValueError(
                f"ModelConfig.arch: unknown architecture {self.arch!r}; expected one of {tuple(DECODERS)}"
            )
        if self.encoder not in MIT_VARIANTS:
            raise ValueError(
                f"ModelConfig.encoder: unknown encoder {self.encoder!r}; expected one of {tuple(MIT_VARIANTS)}"
            )
        if self.head_stride not in (1, 4):
            raise ValueError(f"ModelConfig.head_stride must be 1 or 4, got {self.head_stride!r}")
        if self.head_stride != 1 and self.arch != "depthnet":
            raise ValueError(
                f"ModelConfig.head_stride: only the depthnet decoder has it (arch {self.arch!r})"
            )
        if not self.max_depth > 0:
            raise ValueError(f"ModelConfig.max_depth must be > 0, got {self.max_depth}")
        self.aspp_rates = tuple(int(r) for r in self.aspp_rates)
        self.input_mean = tuple(float(v) for v in self.input_mean)
        self.input_std = tuple(float(v) for v in self.input_std)

    @property
    def name(self) -> str:
        """The `MODELS` name of this decoder + encoder pair, e.g. ``depthnet_b4``."""
        for name, fields in MODELS.items():
            if (fields["arch"], fields["encoder"]) == (self.arch, self.encoder):
                return name
        return f"{self.arch}+{self.encoder}"

    def to_dict(self) -> dict[str, Any]:
        """Plain python types only, so `torch.load(weights_only=True)` can read it back."""
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        d = {k: v for k, v in d.items() if k not in RETIRED_FIELDS}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(
                f"ModelConfig: unknown field(s) {sorted(unknown)}; known fields are {sorted(known)}"
            )
        return cls(**d)


_IMAGENET = dict(input_mean=IMAGENET_MEAN, input_std=IMAGENET_STD)
#: GLPDepth feeds [0, 1] RGB without ImageNet normalisation (its reference implementation,
#: Kim et al., GLPDepth, 2022); the paper's network keeps the statistics its encoder was trained with.
_UNNORMALISED = dict(input_mean=(0.0, 0.0, 0.0), input_std=(1.0, 1.0, 1.0))

#: Variant name -> `ModelConfig` fields. ``depthnet_b4`` is the paper's network.
MODELS: dict[str, dict[str, Any]] = {
    "depthnet_b0": dict(arch="depthnet", encoder="mit_b0", **_IMAGENET),
    "depthnet_b1": dict(arch="depthnet", encoder="mit_b1", **_IMAGENET),
    "depthnet_b2": dict(arch="depthnet", encoder="mit_b2", **_IMAGENET),
    "depthnet_b3": dict(arch="depthnet", encoder="mit_b3", **_IMAGENET),
    "depthnet_b4": dict(arch="depthnet", encoder="mit_b4", **_IMAGENET),
    "depthnet_b5": dict(arch="depthnet", encoder="mit_b5", **_IMAGENET),
    "glpdepth_b0": dict(arch="glpdepth", encoder="mit_b0", **_UNNORMALISED),
    "glpdepth_b1": dict(arch="glpdepth", encoder="mit_b1", **_UNNORMALISED),
    "glpdepth_b2": dict(arch="glpdepth", encoder="mit_b2", **_UNNORMALISED),
    "glpdepth_b3": dict(arch="glpdepth", encoder="mit_b3", **_UNNORMALISED),
    "glpdepth_b4": dict(arch="glpdepth", encoder="mit_b4", **_UNNORMALISED),
    "glpdepth_b5": dict(arch="glpdepth", encoder="mit_b5", **_UNNORMALISED),
}
