# @package _global_
# G2L-Net baseline: PointNet features, box-corner rotation regression.
# Ablation switches (paper Table 3): 3DGC=no DEF=yes OPR=no DR=no.
task_name: g2l
model:
  net:
    encoder: pointnet
    rotation_head: g2l
  loss:
    rec: 0.0
data:
  augment:
    deform: true
