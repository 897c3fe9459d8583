# FS-Net at 1/8 width on few points: for tests and smoke runs only.
defaults:
  - fsnet
  - _self_

net:
  encoder_widths: [16, 16, 32, 32, 64]
  seg_widths: [64, 64]
  rot_widths: [128, 32]
  rot_fc_width: 32
  res_widths: [16, 32, 64]
  res_fc_widths: [32, 16]
  num_head_points: 64
