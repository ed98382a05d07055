defaults:
  - default

device: cpu
num_workers: 0
pin_memory: false
