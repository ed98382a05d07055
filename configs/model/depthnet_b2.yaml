# the paper's decoder on MiT-B2 (a lighter network for the ground station)
name: depthnet_b2
pretrained: null   # MiT-B2 ImageNet weights: official mit_b2.pth or HuggingFace nvidia/mit-b2 (a local file)
overrides: {}      # ModelConfig fields, e.g. {drop_path_rate: 0.0}; max_depth comes from data.max_depth
