# GLPDepth baseline (Kim et al. 2022), MiT-B4 (61.2M parameters)
name: glpdepth_b4
pretrained: null   # MiT-B4 ImageNet weights: official mit_b4.pth or HuggingFace nvidia/mit-b4 (a local file)
overrides: {}      # ModelConfig fields, e.g. {drop_path_rate: 0.0}; max_depth comes from data.max_depth
