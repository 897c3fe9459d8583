# fsnet_cpu with the paper-width residual PointNet, and the rotation decoders also given the centred point
# coordinates (net.rot_coords: the red axis needs to know where a part is; docs/design_decisions.md).
defaults:
  - fsnet_cpu
  - _self_

net:
  rot_coords: true
  res_widths: [128, 256, 512]
  res_fc_widths: [256, 128]
