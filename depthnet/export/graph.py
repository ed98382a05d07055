"""The module that gets exported: optional pre-processing and resizing around the network (torch).

The network's convolutions keep their own export form (`depthnet.models.decoders.ConvGate`
writes its gate as two convolutions under ``torch.onnx.is_in_onnx_export()``); this wrapper
adds what the deployment contract (`depthnet.runtime.contract`) puts in the graph. The linear
correction is not in it: the runner applies it to the read-out distances (metadata only).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from depthnet.camera import SIZE_MULTIPLE
from depthnet.inference import FramePreprocess


def round_to_multiple(n, multiple: int = SIZE_MULTIPLE):
    """Nearest multiple of `multiple`, ties to even: equals `depthnet.camera.fit_to_multiple` for n > multiple / 2.

    Integer ops only (``//``, ``%``, ``+``), so tracing and torch.export record them on the
    dynamic input size instead of baking a constant: with n = q*m + r, subtracting 1 from the
    rounding offset when q is even turns "ties up" into "ties to even".
    """
    half = multiple // 2
    return (n + half - 1 + (n // multiple) % 2) // multiple * multiple


class DeployGraph(nn.Module):
    """What gets exported: [FramePreprocess] -> [resize to /32] -> network -> [resize back].

    ``forward`` takes the normalised ``(B, 3, H, W)`` batch, or with ``embed_preprocessing`` one
    uint8 ``(H, W, 3)`` BGR frame, and returns the raw ``(B, 1, H, W)`` depth in metres.
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        embed_preprocessing: bool = False,
        resize_to_multiple: bool = False,
    ) -> None:
        super().__init__()
        self.model = model
        self.embed_preprocessing = bool(embed_preprocessing)
        self.resize_to_multiple = bool(resize_to_multiple)
        cfg = model.config
        self.preprocess = FramePreprocess(cfg.input_mean, cfg.input_std) if embed_preprocessing else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.preprocess is not None:
            h, w = x.shape[0], x.shape[1]
            x = self.preprocess(x)
        else:
            h, w = x.shape[2], x.shape[3]
        if self.resize_to_multiple:
            size = (round_to_multiple(h), round_to_multiple(w))
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        depth = self.model(x)
        if self.resize_to_multiple:
            depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False)
        return depth
