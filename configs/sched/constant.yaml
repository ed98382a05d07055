name: constant
warmup_steps: null
warmup_ratio: 0.0
warmup_start_factor: 0.01
