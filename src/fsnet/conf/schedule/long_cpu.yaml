# @package _global_
# demo_cpu for 18 epochs, learning rate halved every 6.
#   fsnet-train +experiment=med5 model=fsnet_cpu +schedule=long_cpu
defaults:
  - demo_cpu

trainer:
  max_epochs: 18
model:
  scheduler:
    step_size: 6
