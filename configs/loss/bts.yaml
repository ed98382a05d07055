# BTS: 10 * sqrt(mean d^2 - 0.85 mean(d)^2), ground truth > 0.1 m
preset: bts
overrides:
  min_depth: 0.1
