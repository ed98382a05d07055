"""The depth network: a MiT encoder, a decoder, sigmoid x max_depth.

`forward(image) -> depth` and nothing else (STYLE §5): the input is the normalised
(B, 3, H, W) float batch (H, W multiples of 32), the output (B, 1, H, W) metric depth in
(0, max_depth). Normalisation, resizing, TTA and colour order live in `depthnet.inference`.
"""

from __future__ import annotations

import torch
from torch import nn

from depthnet.models.config import ModelConfig
from depthnet.models.decoders import ASPPSimpleGateDecoder, GLPDecoder
from depthnet.models.mit import build_mit


class DepthNetwork(nn.Module):
    """Encoder -> decoder -> ``sigmoid * max_depth`` (papers/000 Fig. 1; GLPDepth for arch=glpdepth)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = build_mit(config.encoder, drop_path_rate=config.drop_path_rate)
        channels = tuple(self.encoder.channels)
        if config.arch == "depthnet":
            self.decoder = ASPPSimpleGateDecoder(
                channels, config.decoder_channels, config.aspp_channels, config.aspp_rates
            )
        else:
            self.decoder = GLPDecoder(channels, config.decoder_channels)
        self.max_depth = float(config.max_depth)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.decoder(self.encoder(image))) * self.max_depth

    def set_grad_checkpointing(self, enabled: bool = True) -> None:
        """Activation checkpointing of the encoder blocks (use_reentrant=False)."""
        self.encoder.grad_checkpointing = enabled
