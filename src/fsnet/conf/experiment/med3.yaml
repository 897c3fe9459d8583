# @package _global_
# 3DGC + decoupled rotation, no reconstruction.
# Ablation switches (paper Table 3): 3DGC=yes DEF=yes OPR=no DR=yes.
task_name: med3
model:
  net:
    encoder: 3dgc
    rotation_head: decoupled
  loss:
    rec: 0.0
data:
  augment:
    deform: true
