# GLPDepth decoder on MiT-B0 (tests, benchmarks)
name: glpdepth_b0
pretrained: null   # MiT-B0 ImageNet weights: official mit_b0.pth or HuggingFace nvidia/mit-b0 (a local file)
overrides: {}      # ModelConfig fields, e.g. {drop_path_rate: 0.0}; max_depth comes from data.max_depth
