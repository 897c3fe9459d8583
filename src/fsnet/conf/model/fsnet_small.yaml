# FS-Net at 1/4 width for CPU runs (same structure as the paper's, fewer channels and points).
defaults:
  - fsnet
  - _self_

net:
  encoder_widths: [32, 32, 64, 64, 128]
  seg_widths: [128, 128]
  rot_widths: [256, 64]
  rot_fc_width: 64
  res_widths: [32, 64, 128]
  res_fc_widths: [64, 32]
  num_head_points: 256
