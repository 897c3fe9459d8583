# @package _global_
# Med5 with the residual loss off: the shape part alone (segmentation, reconstruction, rotation), stage 1 of the
# two-stage recipe (README "Two stages"). No other term reaches the residual PointNet, so it stays untrained and
# the pose metric of this run's own test means little; checkpoints select on the validation loss.
#   fsnet-train +experiment=shape model=fsnet_cpu +schedule=demo_cpu
defaults:
  - med5
  - _self_

task_name: shape
model:
  loss:
    res: 0.0
callbacks:
  model_checkpoint:
    monitor: val/loss_total
    mode: min
