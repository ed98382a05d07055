"""depthnet: monocular depth estimation for robots and drones.

MiT (SegFormer) encoder + ASPP + a GLPDepth-style decoder with SimpleGate blocks [Part 2], trained with the scale-invariant log loss on NYU Depth V2.

``import depthnet`` loads nothing else: no torch, no hydra (`depthnet.load` imports its backend on
first use). The subpackages are imported by name
(``depthnet.training``, ``depthnet.evaluation``, ...); the command line is ``depthnet``
(depthnet/cli.py). The names of `_LAZY` are attributes that import their module on first use
(PEP 562), e.g. ``depthnet.from_pretrained(DIR)`` (`depthnet.models.pretrained.from_pretrained`,
torch).
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: attribute -> the module that defines it, imported when the attribute is first read.
_LAZY = {
    "load": "depthnet.api",
    "DepthEstimator": "depthnet.api",
    "from_pretrained": "depthnet.models.pretrained",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later reads skip this function
        return value
    raise AttributeError(f"module 'depthnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
