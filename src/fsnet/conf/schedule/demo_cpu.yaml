# @package _global_
# The short CPU run of `make demo`: FS-Net at 1/4 width on 512 points, a few epochs on the demo data.
defaults:
  - override /model: fsnet_small

data:
  batch_size: 16
  num_workers: 2
  val_frames: 20
  train_points:
    n_points: 512
model:
  net:
    num_head_points: 256
  loss:
    rot: 0.01        # the paper's 0.001 needs its 50 epochs; a short run needs the rotation signal sooner
  scheduler:
    step_size: 4
trainer:
  max_epochs: 6
  log_every_n_steps: 5
