# no TensorBoard (metrics.json, checkpoints and the console log are still written)
tensorboard: false
log_every_steps: 20
image_every_steps: null
num_images: 4
cmap: magma
max_error: 1.0
