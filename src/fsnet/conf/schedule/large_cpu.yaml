# @package _global_
# The CPU schedule for quality: demo_cpu's budget for 24 epochs, learning rate halved every 8, meant for the
# larger synthetic training split (3.3-3.6 min per epoch on 2 idle cores).
#   fsnet-train +experiment=med5 model=fsnet_cpu_large data=synthetic_large +schedule=large_cpu
defaults:
  - demo_cpu

data:
  val_frames: 100
trainer:
  max_epochs: 24
model:
  scheduler:
    step_size: 8
