"""Small array helpers shared by the metrics, read-out and visualisation modules."""

from __future__ import annotations

import numpy as np
import torch


def as_hw(x, what: str = "depth map", dtype=np.float64) -> np.ndarray:
    """A single HxW map as numpy (float64 by default; ``dtype=None`` keeps float32/float64 as
    they are, without a copy): accepts numpy or torch, drops leading size-1 axes ((1, 1, H, W),
    (1, H, W)); anything else is refused naming `what`."""
    if isinstance(x, torch.Tensor):
        x = x.detach()
        if x.dtype not in (torch.float32, torch.float64):
            x = x.float()
        x = x.cpu().numpy()
    a = np.asarray(x, dtype=dtype)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2:
        raise ValueError(f"{what}: expected one HxW map, got shape {np.shape(x)}")
    return a
