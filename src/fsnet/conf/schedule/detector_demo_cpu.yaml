# @package _global_
# The compute budget of `make demo` for the detector: half resolution (320x240 letterboxed into 320x256), a few
# epochs.
#   fsnet-train +experiment=detector_tiny +schedule=detector_demo_cpu
data:
  image_size: [256, 320]
  batch_size: 8
  num_workers: 2
  val_frames: 40
trainer:
  max_epochs: 4
  log_every_n_steps: 5
