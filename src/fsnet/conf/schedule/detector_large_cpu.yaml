# @package _global_
# YOLOv3-tiny on the larger synthetic training split of `fsnet-synth +preset=demo_large` (2000 frames over 16
# instances per category; the same 100 test frames as the demo data): 18 epochs (4500 steps; about 75 minutes
# on 2 idle cores). Measured 2026-12-15: test mAP@0.5 80.9, mAP@0.5:0.95 46.7.
#   fsnet-synth +preset=demo_large root=data/synthetic_large
#   fsnet-train +experiment=detector_tiny +schedule=detector_large_cpu
defaults:
  - detector_demo_cpu

data:
  root: ${paths.data_dir}/synthetic_large
  val_frames: 50
trainer:
  max_epochs: 18
  check_val_every_n_epoch: 2
synth_preset: demo_large   # what fsnet-train generates when data.root is missing
