# GLPDepth: sqrt(mean d^2 - 0.5 mean(d)^2)
preset: glpdepth
overrides: {}
