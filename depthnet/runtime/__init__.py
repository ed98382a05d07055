"""Torch-free runtimes of exported models: the metadata contract, the frame contract, ONNX Runtime,
OpenVINO, the YOLO detector, and the loader that maps a file to its runtime.

`depthnet.load` (depthnet/api.py) is the public way to get a predictor; `depthnet.runtime.loader`
is the layer under it. PyTorch is imported only by `torch_runtime` (a checkpoint run in place of
an exported model), and OpenVINO only by `openvino_runtime`, when those modules are.

Where to add a runtime: a module here with a class that has ``predict(frame_bgr) -> metres``,
``meta`` (`contract.DeployMetadata`), ``path`` and ``providers``, and its name in
`loader.BACKENDS`.
"""

from depthnet.runtime.contract import DeployMetadata, read_metadata
from depthnet.runtime.frames import check_frame
from depthnet.runtime.onnx_runtime import OnnxDepthModel

__all__ = ["DeployMetadata", "OnnxDepthModel", "check_frame", "read_metadata"]
