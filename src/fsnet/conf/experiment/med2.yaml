# @package _global_
# 3DGC + observed-point reconstruction, corner head.
# Ablation switches (paper Table 3): 3DGC=yes DEF=yes OPR=yes DR=no.
task_name: med2
model:
  net:
    encoder: 3dgc
    rotation_head: g2l
  loss:
    rec: 1.0
data:
  augment:
    deform: true
