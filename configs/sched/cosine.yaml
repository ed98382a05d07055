# linear warmup, then cosine decay to min_lr_ratio x lr
name: cosine
warmup_steps: null
warmup_ratio: 0.02
warmup_start_factor: 0.01
min_lr_ratio: 0.0
