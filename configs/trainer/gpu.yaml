defaults:
  - default

device: cuda
precision: bf16
num_workers: 8
