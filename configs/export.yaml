# ONNX export of a trained checkpoint (docs/deployment.md), or its Hugging Face Hub folder (docs/sharing.md).
#   depthnet export ckpt_path=CKPT output=model.onnx [key=value ...]
#   depthnet export ckpt_path=CKPT format=pretrained output=DIR [results=RUN/results.json]
# Every key below can be overridden on the command line, hydra style (parity.sizes='[[480,640]]').

defaults:
  - data: synthetic        # frames for int8 calibration (train split) and the precision errors (val split)
  - _self_
  - override hydra/hydra_logging: disabled
  - override hydra/job_logging: disabled

ckpt_path: ???             # depthnet checkpoint (depthnet.checkpoint format); the network is rebuilt from it alone
format: onnx               # onnx | pretrained: the Hugging Face Hub folder (config.json, model.safetensors,
                           # README.md model card; docs/sharing.md) at output=DIR; the keys below are ONNX-only
results: null              # format=pretrained: an evaluator results.json whose metrics go into the model card
output: model.onnx         # fp32 model; reduced-precision variants go next to it as <stem>.<precision>.onnx
exporter: torchscript      # torchscript (legacy tracer, ~2 s for B0) | dynamo (torch.export, ~30 s for B0); same numbers
opset: 17                  # >= 17: LayerNormalization stays one op (the ONNX operator exists from opset 17)
example_size: [64, 96]     # trace input H, W (multiples of 32); the exported sizes are dynamic anyway
embed_preprocessing: false # true: input is one uint8 HxWx3 BGR frame; false: float32 NCHW normalised RGB
resize_to_multiple: false  # true: the graph resizes any H, W >= 32 to the nearest multiple of 32 and the depth back
calibration: null          # calibration YAML (python -m depthnet.calibration ...): c_o, c_s stored in the metadata;
                           # the graph outputs the raw depth, the ground station corrects the read-out distances
check: true                # onnx.checker.check_model(full_check=True)
provider: cpu              # ONNX Runtime execution provider for the checks: cpu | cuda | tensorrt
report: null               # write a JSON report (metadata, parity, precision errors) here

parity:                    # ONNX Runtime vs the PyTorch inference path; non-zero exit on failure
  enabled: true
  sizes: [[480, 640], [352, 480]]  # input H, W; the second size also runs batch + 1 (float input)
  batch: 1
  atol: 1.0e-3             # metres, max absolute error
  seed: 0
  openvino: auto           # also OpenVINO fp32 vs ONNX Runtime (same sizes, atol): auto = when openvino is installed

precisions: []             # reduced-precision variants: any of fp16, int8_dynamic, int8_static (a list or one value)

data:                      # frames at the drone's 480x640, whatever the data config (NYU and folder already are)
  height: 480
  width: 640

quantization:
  size: [480, 640]         # frames are resized to this H, W for calibration and the error measurement
  calibration_frames: 8    # int8_static: full, unaugmented frames of the data config's train split (data=nyu data.root=...)
  eval_frames: 16          # error vs fp32 measured on frames of the data config's val split (auto reads it)
  int8_ops: [MatMul]       # ops quantised to int8 (null: every op onnxruntime can quantise). Conv is left
                           # out: with trained weights int8 convs cost depthnet_b4 3.3-16 % abs rel (docs/deployment.md)
  fp16_head_fp32: false    # keep sigmoid * max_depth in fp32 in the fp16 model

hydra:
  output_subdir: null      # no .hydra/ folder, no log files: an export writes only its models
  run:
    dir: .
