"""Export of a trained network (PyTorch): ONNX graph and parity checks (`exporter`, `graph`),
reduced-precision ONNX variants (`variants`) and NNCF int8 OpenVINO models (`nncf_quant`).

Needs the ``[export]`` extra (torch, onnx); the models it writes run on the torch-free runtimes of
`depthnet.runtime`.
"""
