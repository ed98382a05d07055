"""A depthnet checkpoint run by PyTorch behind the `OnnxDepthModel` interface (imports torch)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
from torch import nn

from depthnet.checkpoint import check_finite_weights
from depthnet.errors import ModelInputError, ProviderUnavailableError
from depthnet.inference import frame_to_tensor, network_input, predict_depth, prepare_inference_model
from depthnet.models.pretrained import from_pretrained
from depthnet.precision import get_precision, names
from depthnet.runtime.contract import DeployMetadata
from depthnet.runtime.frames import check_frame


class TorchDepthModel:
    """A depthnet checkpoint run by PyTorch, with the interface of `OnnxDepthModel`
    (``meta``, ``path``, ``providers``, ``prepare``, ``run``, ``predict``), so the ground station
    and ``bench/deploy.py`` can use it in place of an ONNX model.

    Inference is the shared path of `depthnet.inference` (`prepare_inference_model`,
    `predict_depth`): normalisation from the checkpoint's model config, frames whose sides are
    not multiples of 32 resized and the depth resized back. ``precision``: a PyTorch inference
    precision of `depthnet.precision` (fp32 | bf16); ``bf16`` (channels_last) is the fastest
    reduced-precision path on CPUs with AMX / AVX-512-BF16 (docs/deployment.md section 4). The
    output is the raw depth; the runner corrects the read-out distances with ``--calibration``.
    Weights holding NaN or inf are refused (ValueError naming the tensors).
    """

    def __init__(
        self,
        model_or_path,
        precision: str = "fp32",
        *,
        device: str = "cpu",
        threads: int | None = None,
        channels_last: bool | None = None,
    ) -> None:
        try:
            precision = get_precision(precision, "torch_inference").name
        except ValueError:
            raise ValueError(
                f"unknown precision {precision!r} for a PyTorch model; expected one of {names('torch_inference')}"
            ) from None
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ProviderUnavailableError(
                f"device {device!r} requested but torch.cuda.is_available() is False"
            )
        if threads:
            torch.set_num_threads(int(threads))
        if isinstance(model_or_path, nn.Module):  # a copy: the caller's network keeps its dtype and layout
            net, self.path = copy.deepcopy(model_or_path), Path("<in-memory model>")
        else:
            self.path = Path(model_or_path)
            if not self.path.is_file():
                raise FileNotFoundError(f"checkpoint not found: {self.path}")
            net = from_pretrained(self.path)
        if not hasattr(net, "config") or not hasattr(net.config, "to_dict"):
            raise ModelInputError(f"{self.path}: not a depthnet network (no model config)")
        check_finite_weights(net.state_dict(), str(self.path))
        self.channels_last = precision == "bf16" if channels_last is None else bool(channels_last)
        self.net = prepare_inference_model(net, precision, channels_last=self.channels_last, device=device)
        self.device = torch.device(device)
        self.meta = DeployMetadata.create(
            net.config.to_dict(),
            embed_preprocessing=False,
            resize_to_multiple=True,
            exporter="pytorch (no export)",
            opset=0,
            precision=precision,
            checkpoint=str(self.path),
        )
        layout = ", channels_last" if self.channels_last else ""
        self.providers = [f"PyTorch {self.device.type} {precision}{layout}"]

    def prepare(self, frame_bgr: np.ndarray) -> tuple[torch.Tensor, tuple[int, int]]:
        """The network input for one frame (`depthnet.inference.network_input`) and its size."""
        check_frame(frame_bgr)
        x = network_input(frame_to_tensor(frame_bgr).to(self.device), self.net, resize_to_multiple=True)
        return x, tuple(x.shape[-2:])

    @torch.inference_mode()
    def run(self, model_input: torch.Tensor) -> torch.Tensor:
        """The network alone on a prepared input (what `bench/deploy.py` times)."""
        return self.net(model_input)

    @torch.inference_mode()
    def predict(self, frame_bgr: np.ndarray) -> np.ndarray:
        """HxW float32 depth (metres) for one BGR uint8 frame."""
        check_frame(frame_bgr)
        depth = predict_depth(self.net, frame_to_tensor(frame_bgr).to(self.device), resize_to_multiple=True)
        return depth[0, 0].cpu().numpy()

    @torch.inference_mode()
    def predict_batch(self, frames_bgr) -> list[np.ndarray]:
        """`predict` for each frame; frames of one size go through the network as one batch."""
        frames_bgr = list(frames_bgr)
        out: list[np.ndarray | None] = [None] * len(frames_bgr)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, f in enumerate(frames_bgr):
            check_frame(f)
            groups.setdefault(tuple(f.shape[:2]), []).append(i)
        for idx in groups.values():
            x = torch.cat([frame_to_tensor(frames_bgr[i]) for i in idx]).to(self.device)
            depth = predict_depth(self.net, x, resize_to_multiple=True).cpu().numpy()
            for i, d in zip(idx, depth[:, 0]):
                out[i] = d
        return out
