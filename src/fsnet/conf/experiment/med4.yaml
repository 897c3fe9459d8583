# @package _global_
# 3DGC + reconstruction + decoupled rotation, without deformation.
# Ablation switches (paper Table 3): 3DGC=yes DEF=no OPR=yes DR=yes.
task_name: med4
model:
  net:
    encoder: 3dgc
    rotation_head: decoupled
  loss:
    rec: 1.0
data:
  augment:
    deform: false
