# Closed-loop simulation of the pedestrian-following drone (docs/simulation.md):
#   depthnet simulate [sim=walking] [depth=model model_path=RUN/model.onnx] [key=value ...]
# The `sim` group is the scenario (room, pedestrian, drone, disturbance, detection events);
# the `control` group the controller and the safety supervisor (controller.*, safety.*);
# the keys below pick what runs in the loop. Outputs in the run dir: trace.jsonl, summary.json,
# figures/{trajectory,distance,bearing,modes}.{png,pdf}.
defaults:
  - sim: paper
  - control: default     # controller.* and safety.* (configs/control/default.yaml)
  - paths: default
  - _self_

depth: oracle            # oracle: the true depth | model: the network given by `model_path`
model_path: null         # depth=model: a depthnet checkpoint (.pt) or an exported ONNX model (.onnx)
provider: cpu            # cpu | cuda (| tensorrt for ONNX)
threads: null            # intra-op threads of the depth model and the detector (null: the runtime's default)
precision: auto          # auto (bf16 where the CPU runs it natively, a measured int8 variant, else fp32) | fp32 | bf16
backend: auto            # auto (OpenVINO for an exported model where installed, else onnxruntime; torch for a checkpoint) | onnxruntime | openvino | torch
calibration: null        # calibration YAML: D_c = c_o + c_s * D on the host (an ONNX model's embedded one is used as it is)
readout: 17pt            # box read-out: 17pt (the paper's) | d_min | d_avg | d_median
detector: null           # YOLO ONNX model (ultralytics v5/v8 layout) run on every frame; null: the renderer's true box
detector_conf: 0.25
detector_classes: [0]    # COCO person
timing: fixed            # fixed: sim.control_period_s per step (reproducible) | measured: the wall time of detector + depth + read-out + control
seed: 0                  # room appearance, random detection drops, gusts
# --- people, tracking, live view and records (docs/tracking.md, docs/flying.md) ---
target: nearest          # whom to follow: nearest | largest | center | score | id=N (the ground station's --target)
boxes: true              # true: the renderer's boxes | perturbed: jitter, misses, false boxes (depthnet.sim.people)
view: null               # HOST:PORT: serve the Foxglove live view while it runs
record: null             # FILE.mcap: record the run (replay: depthnet replay FILE.mcap)
figures: true            # PNG + PDF figures (needs matplotlib)
out_dir: null            # default: the hydra run dir

hydra:
  run:
    dir: ${paths.log_dir}/simulate/${sim.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
