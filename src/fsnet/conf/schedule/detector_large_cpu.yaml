# @package _global_
# YOLOv3-tiny at half resolution for 18 epochs (4500 steps on the larger training split), validated every 2.
#   fsnet-train +experiment=detector_tiny data=frames_large +schedule=detector_large_cpu
defaults:
  - detector_demo_cpu

data:
  val_frames: 100
trainer:
  max_epochs: 18
  check_val_every_n_epoch: 2
