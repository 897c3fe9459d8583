# @package _global_
# The documented CPU schedule of YOLOv3-tiny on the demo data (half resolution, 60 epochs, mosaic 0.5).
#   fsnet-train +experiment=detector_tiny +schedule=detector_long_cpu
defaults:
  - detector_demo_cpu

data:
  val_frames: 50
trainer:
  max_epochs: 60
  check_val_every_n_epoch: 5
