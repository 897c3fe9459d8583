# @package _global_
# The compute budget of `make demo`: a few epochs on 512 points (256 into the heads), small batches, 2 workers.
#   fsnet-train +experiment=med5 model=fsnet_cpu +schedule=demo_cpu
data:
  batch_size: 16
  num_workers: 2
  val_frames: 40
  train_points:
    n_points: 512
model:
  net:
    num_head_points: 256
  scheduler:
    step_size: 4
trainer:
  max_epochs: 6
  log_every_n_steps: 5
