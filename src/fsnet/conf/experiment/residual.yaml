# @package _global_
# FS-Net's residual part (translation and size) trained alone, stage 2 of the two-stage recipe (README "Two
# stages"); checkpoints select on the validation translation error. With model.shape_ckpt=PATH (stage 1's pose
# checkpoint) it trains on that network's predicted masks and is also scored with its rotations (NOCS metric).
#   fsnet-train +experiment=residual model.shape_ckpt=logs/shape/runs/<time>/checkpoints/last.ckpt
#   fsnet-train +experiment=residual model=residual_cpu +schedule=demo_cpu model.shape_ckpt=...
defaults:
  - override /model: residual

task_name: residual
requires_module: fsnet.models.residual_module.ResidualModule   # fsnet-train refuses model=fsnet_* here
callbacks:
  model_checkpoint:
    monitor: val/translation_error_cm/mean
    mode: min
