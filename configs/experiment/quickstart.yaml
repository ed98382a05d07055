# @package _global_
# A few minutes on a laptop CPU: depthnet_b0 from scratch on the built-in synthetic rooms at
# 96x128. Gives a network that clearly beats the best constant depth (tests/test_train_convergence.py).
#   python train.py experiment=quickstart
defaults:
  - override /model: depthnet_b0
  - override /data: synthetic
  - override /loss: paper
  - override /optim: adamw
  - override /sched: warmup_poly
  - override /trainer: cpu

task_name: quickstart

model:
  pretrained: null
  overrides:
    drop_path_rate: 0.0   # too few steps for stochastic depth to pay off

data:
  height: 96
  width: 128
  num_train: 2000
  num_val: 48

optim:
  lr: 1.0e-3
  weight_decay: 1.0e-2

sched:
  warmup_ratio: 0.05
  min_lr_ratio: 0.05

trainer:
  max_steps: 300
  batch_size: 8
  val_every_steps: 100
  val_every_epochs: null
  val_batch_size: 16
  ckpt_every_steps: 100

logger:
  log_every_steps: 10
  image_every_steps: 100
