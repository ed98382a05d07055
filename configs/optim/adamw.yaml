# AdamW with parameter groups: no weight decay on norms, biases and 1-D parameters
name: adamw
lr: 1.0e-4
weight_decay: 1.0e-2
betas: [0.9, 0.999]
eps: 1.0e-8
encoder_lr_mult: 1.0   # encoder lr = lr x this (e.g. 0.1 to fine-tune a pretrained encoder gently)
