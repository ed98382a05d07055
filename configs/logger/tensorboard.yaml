# TensorBoard under RUN/tb: scalars, image panels, hparams
tensorboard: true
log_every_steps: 20     # train/loss, lr, grad_norm, images_per_s, memory
image_every_steps: 500  # train panel (input | GT | prediction | error); null = off. val panels at every validation
num_images: 4           # rows of a panel
cmap: magma             # depth colour map, fixed range 0..data.max_depth
max_error: 1.0          # metres: top of the error colour range
