"""Small array helpers shared by the metrics, read-out and visualisation modules."""

from __future__ import annotations

import numpy as np


def as_hw(x, what: str = "depth map") -> np.ndarray:
    """A single HxW map as float64 numpy: accepts numpy or torch, drops leading size-1 axes
    ((1, 1, H, W), (1, H, W)); anything else is refused naming `what`."""
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2:
        raise ValueError(f"{what}: expected one HxW map, got shape {np.shape(x)}")
    return a
