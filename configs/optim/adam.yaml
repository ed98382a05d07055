# Adam without weight decay (GLPDepth); identical to AdamW with weight_decay 0
name: adam
lr: 1.0e-4
weight_decay: 0.0
betas: [0.9, 0.999]
eps: 1.0e-8
encoder_lr_mult: 1.0
