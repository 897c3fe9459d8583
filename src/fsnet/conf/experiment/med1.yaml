# @package _global_
# 3DGC encoder with the G2L corner head, no reconstruction.
# Ablation switches (paper Table 3): 3DGC=yes DEF=yes OPR=no DR=no.
task_name: med1
model:
  net:
    encoder: 3dgc
    rotation_head: g2l
  loss:
    rec: 0.0
data:
  augment:
    deform: true
