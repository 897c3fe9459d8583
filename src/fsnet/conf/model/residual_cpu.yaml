# The residual part of model=fsnet_cpu (and fsnet_small): 1/4 width.
defaults:
  - residual
  - _self_

net:
  res_widths: [32, 64, 128]
  res_fc_widths: [64, 32]
  num_head_points: 256
