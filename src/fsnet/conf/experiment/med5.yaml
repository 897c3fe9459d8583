# @package _global_
# Full FS-Net: 3DGC, deformation, reconstruction, decoupled rotation.
# Ablation switches (paper Table 3): 3DGC=yes DEF=yes OPR=yes DR=yes.
task_name: med5
model:
  net:
    encoder: 3dgc
    rotation_head: decoupled
  loss:
    rec: 1.0
data:
  augment:
    deform: true
