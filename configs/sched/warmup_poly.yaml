# linear warmup, then poly decay (BTS: power 0.9); from the real number of optimizer steps
name: poly
warmup_steps: null          # explicit warmup length; null = warmup_ratio x total steps
warmup_ratio: 0.02
warmup_start_factor: 0.01   # lr multiplier at step 0
power: 0.9
min_lr_ratio: 0.1           # final lr = lr x this (BTS: 0.1)
