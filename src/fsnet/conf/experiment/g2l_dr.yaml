# @package _global_
# G2L + decoupled rotation.
# Ablation switches (paper Table 3): 3DGC=no DEF=yes OPR=no DR=yes.
task_name: g2l_dr
model:
  net:
    encoder: pointnet
    rotation_head: decoupled
  loss:
    rec: 0.0
data:
  augment:
    deform: true
