"""Depth decoders on MiT features: the GLPDepth decoder and its ASPP + SimpleGate variant.

* `GLPDecoder` follows GLPDepth (Kim et al., "Global-Local Path Networks for Monocular Depth
  Estimation with Vertical CutDepth", 2022, and its reference implementation): a 1x1
  bottleneck on the stride-32 map, 1x1 skip projections of the stride-16 and stride-8 maps,
  three Selective Feature Fusion (SFF) modules with Conv-BN-ReLU, five bilinear x2 upsamplings
  and a Conv-ReLU-Conv head.
* `ASPPSimpleGateDecoder` is the decoder of [Part 2 §2.2, Fig. 1-2]: ASPP
  right after the encoder, channel reduction, three DecoderBlocks merging the three skip
  connections, a ConvBlock head; every GLPDepth "Conv(c) + BN + ReLU" becomes "Conv(2c) +
  SimpleGate" (NAFNet, Chen et al. 2022), so the decoder has no normalisation layer and widths
  are kept.

Both return the pre-sigmoid depth logits at input resolution (B, 1, H, W); the network class
applies sigmoid x max_depth. All resampling sizes come from tensor shapes at run time, so the
graph exports to ONNX with dynamic height and width.

`DECODERS` names them for `ModelConfig.arch`: adding a decoder is one builder function
``(encoder channels, settings) -> module`` and one line there; the settings are any object
with the `DecoderSettings` fields (`depthnet.models.config.ModelConfig` is one), so this module
needs nothing from the config module that names its decoders.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import torch
import torch.nn.functional as F
from torch import nn


class DecoderSettings(Protocol):
    """The fields of a model config that the decoder builders read."""

    decoder_channels: int
    aspp_channels: int
    aspp_rates: Sequence[int]
    head_stride: int


def upsample2x(x: torch.Tensor) -> torch.Tensor:
    """Bilinear x2 upsampling, align_corners=False (as GLPDepth)."""
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)


class SimpleGate(nn.Module):
    """NAFNet's SimpleGate: split the channels in two halves and multiply them (no parameters)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = x.chunk(2, dim=1)
        return a * b


def conv3x3(cin: int, cout: int, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, padding=dilation, dilation=dilation)


class ConvGate(nn.Sequential):
    """``Conv(cin -> 2*cout) + SimpleGate``: the BN-free replacement of ``Conv + BN + ReLU``.

    Eager PyTorch runs one convolution and multiplies its two channel halves. Under ONNX export
    the convolution is written as two convolutions, one per half, whose outputs are multiplied:
    the same maths, but ONNX has no views, so the one-conv form costs two Slice copies of the
    whole 2*cout map, while two convs write the halves directly (docs/deployment.md has the
    timings).
    The state dict is the plain ``Sequential(Conv2d, SimpleGate)`` one (keys ``0.weight``, ``0.bias``).
    """

    def __init__(self, cin: int, cout: int, kernel: int = 3, dilation: int = 1) -> None:
        padding = dilation * (kernel // 2)
        super().__init__(nn.Conv2d(cin, 2 * cout, kernel, padding=padding, dilation=dilation), SimpleGate())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.onnx.is_in_onnx_export():
            return super().forward(x)
        conv = self[0]
        (w1, w2), (b1, b2) = conv.weight.chunk(2), conv.bias.chunk(2)
        a = F.conv2d(x, w1, b1, padding=conv.padding, dilation=conv.dilation)
        b = F.conv2d(x, w2, b2, padding=conv.padding, dilation=conv.dilation)
        return a * b


def conv_gate(cin: int, cout: int, kernel: int = 3, dilation: int = 1) -> ConvGate:
    """``Conv(cin -> 2*cout) + SimpleGate`` (see `ConvGate`)."""
    return ConvGate(cin, cout, kernel, dilation)


def conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(conv3x3(cin, cout), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class SelectiveFeatureFusion(nn.Module):
    """GLPDepth's SFF: per-pixel two-way attention between a local (skip) and a global path.

    concat(local, global) -> Conv3x3 c + act -> Conv3x3 c/2 + act -> Conv3x3 2 -> sigmoid
    -> local * a0 + global * a1.  ``act`` is BN-ReLU (GLPDepth) or SimpleGate (the paper's decoder).
    """

    def __init__(self, channels: int, simple_gate: bool) -> None:
        super().__init__()
        block = conv_gate if simple_gate else conv_bn_relu
        self.conv1 = block(2 * channels, channels)
        self.conv2 = block(channels, channels // 2)
        self.conv3 = conv3x3(channels // 2, 2)

    def forward(self, local: torch.Tensor, global_: torch.Tensor) -> torch.Tensor:
        attn = torch.sigmoid(self.conv3(self.conv2(self.conv1(torch.cat([local, global_], dim=1)))))
        return local * attn[:, 0:1] + global_ * attn[:, 1:2]


class ASPP(nn.Module):
    """Atrous Spatial Pyramid Pooling (DeepLabv3, Chen et al. 2017) with SimpleGate activations.

    Branches: a 1x1 conv, one 3x3 conv per atrous rate, and image pooling (global average ->
    1x1 conv -> broadcast); concatenated and projected by a 1x1 conv.

    Rates: DeepLabv3 uses 6/12/18 at output stride 16 on 33x33 maps. Here ASPP sits on the
    stride-32 map, which is 15x20 for a 480x640 frame and 14x18 for the 448x576 training crop:
    a rate of 12 or 18 would put all but the centre tap of the kernel into the zero padding,
    turning the branch into a 1x1 conv. Rates (2, 4, 6) give receptive fields of 5, 9 and 13
    cells, i.e. up to the whole height of the map. The width (176 by default) is chosen so the
    whole network lands on the paper's 67M parameters (its Table 1):
    depthnet_b4 has 67,050,887 (encoder 60,842,688 + ASPP/decoder/head 6,208,199).
    """

    def __init__(self, in_channels: int, channels: int, rates: Sequence[int]) -> None:
        super().__init__()
        self.branches = nn.ModuleList([conv_gate(in_channels, channels, kernel=1)])
        self.branches.extend(conv_gate(in_channels, channels, kernel=3, dilation=r) for r in rates)
        self.image_pool = conv_gate(in_channels, channels, kernel=1)
        self.project = conv_gate((len(rates) + 2) * channels, channels, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = [branch(x) for branch in self.branches]
        pooled = self.image_pool(x.mean(dim=(2, 3), keepdim=True))
        outs.append(pooled.expand(-1, -1, x.shape[2], x.shape[3]))
        return self.project(torch.cat(outs, dim=1))


def _skip(cin: int, cout: int) -> nn.Module:
    return nn.Identity() if cin == cout else nn.Conv2d(cin, cout, 1)


class GLPDecoder(nn.Module):
    """GLPDepth decoder (Kim et al., GLPDepth, 2022; layout and widths of its reference
    implementation). With MiT-B4 features it has 378,215 parameters (decoder 340,710 + head
    37,505, the head being counted here)."""

    def __init__(self, in_channels: Sequence[int], channels: int = 64) -> None:
        super().__init__()
        c1, c2, c3, c4 = in_channels
        # a 1x1 projection to the decoder width, or the identity where a stage already has that
        # width, as transformers' GLPN does (GLPNDecoderStage): stage 1 of B1-B5, stage 2 of B0
        self.bot_conv = _skip(c4, channels)
        self.skip_conv1 = _skip(c3, channels)
        self.skip_conv2 = _skip(c2, channels)
        self.skip_conv3 = _skip(c1, channels)
        self.fusion1 = SelectiveFeatureFusion(channels, simple_gate=False)
        self.fusion2 = SelectiveFeatureFusion(channels, simple_gate=False)
        self.fusion3 = SelectiveFeatureFusion(channels, simple_gate=False)
        self.head = nn.Sequential(conv3x3(channels, channels), nn.ReLU(inplace=True), conv3x3(channels, 1))

    def forward(self, features: Sequence[torch.Tensor]) -> torch.Tensor:
        x1, x2, x3, x4 = features
        out = upsample2x(self.bot_conv(x4))
        out = upsample2x(self.fusion1(self.skip_conv1(x3), out))
        out = upsample2x(self.fusion2(self.skip_conv2(x2), out))
        out = upsample2x(upsample2x(self.fusion3(self.skip_conv3(x1), out)))
        return self.head(out)


class ASPPSimpleGateDecoder(nn.Module):
    """The paper's decoder: ASPP -> channel reduction -> 3 DecoderBlocks -> ConvBlock.

    Wiring (the paper's Fig. 1 shows GLPDepth's layout; it gives no exact widths):
    ASPP on the stride-32 map; 1x1 channel reduction of the ASPP output and of the stride-16
    and stride-8 skips to ``channels``; DecoderBlock k = SFF with SimpleGate fusing skip k with
    the upsampled global path; the stride-4 stage-1 map is the third skip. The ConvBlock head
    is Conv3x3(c -> 2c) + SimpleGate + Conv3x3(c -> 1), the SimpleGate form of GLPDepth's head.
    """

    def __init__(
        self,
        in_channels: Sequence[int],
        channels: int = 64,
        aspp_channels: int = 176,
        aspp_rates: Sequence[int] = (2, 4, 6),
        head_stride: int = 1,
    ) -> None:
        super().__init__()
        if head_stride not in (1, 4):
            raise ValueError(f"head_stride must be 1 or 4, got {head_stride!r}")
        self.head_stride = head_stride
        c1, c2, c3, c4 = in_channels
        self.aspp = ASPP(c4, aspp_channels, aspp_rates)
        self.reduce = nn.Conv2d(aspp_channels, channels, 1)
        self.skip_conv1 = nn.Conv2d(c3, channels, 1)
        self.skip_conv2 = nn.Conv2d(c2, channels, 1)
        self.skip_conv3 = _skip(c1, channels)
        self.block1 = SelectiveFeatureFusion(channels, simple_gate=True)
        self.block2 = SelectiveFeatureFusion(channels, simple_gate=True)
        self.block3 = SelectiveFeatureFusion(channels, simple_gate=True)
        self.head = nn.Sequential(conv_gate(channels, channels), conv3x3(channels, 1))

    def forward(self, features: Sequence[torch.Tensor]) -> torch.Tensor:
        x1, x2, x3, x4 = features
        out = upsample2x(self.reduce(self.aspp(x4)))
        out = upsample2x(self.block1(self.skip_conv1(x3), out))
        out = upsample2x(self.block2(self.skip_conv2(x2), out))
        out = self.block3(self.skip_conv3(x1), out)
        if self.head_stride == 4:  # the head on the stride-4 map, its logits upsampled
            return upsample2x(upsample2x(self.head(out)))
        return self.head(upsample2x(upsample2x(out)))


def depthnet_decoder(channels: Sequence[int], config: DecoderSettings) -> nn.Module:
    """The paper's ASPP + SimpleGate decoder."""
    return ASPPSimpleGateDecoder(
        channels, config.decoder_channels, config.aspp_channels, config.aspp_rates, config.head_stride
    )


def glpdepth_decoder(channels: Sequence[int], config: DecoderSettings) -> nn.Module:
    """GLPDepth's decoder (the baseline)."""
    return GLPDecoder(channels, config.decoder_channels)


#: ``ModelConfig.arch`` -> builder(encoder channels, config) of the decoder.
DECODERS: dict[str, Callable[[Sequence[int], DecoderSettings], nn.Module]] = {
    "depthnet": depthnet_decoder,
    "glpdepth": glpdepth_decoder,
}
