"""depthnet: monocular depth estimation for robots and drones.

MiT (SegFormer) encoder + ASPP + a GLPDepth-style decoder with SimpleGate blocks
(papers/000), trained with the scale-invariant log loss on NYU Depth V2.
"""

__version__ = "0.1.0"
