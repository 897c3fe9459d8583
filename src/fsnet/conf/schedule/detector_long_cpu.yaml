# @package _global_
# YOLOv3-tiny at half resolution for 60 epochs, validated every 5.
#   fsnet-train +experiment=detector_tiny +schedule=detector_long_cpu
defaults:
  - detector_demo_cpu

data:
  val_frames: 50
trainer:
  max_epochs: 60
  check_val_every_n_epoch: 5
