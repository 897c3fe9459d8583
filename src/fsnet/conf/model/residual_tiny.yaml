# The residual part of model=fsnet_tiny: for tests and smoke runs only.
defaults:
  - residual
  - _self_

net:
  res_widths: [16, 32, 64]
  res_fc_widths: [32, 16]
  num_head_points: 64
