# @package _global_
# linemod_cpu with as many epochs as fit about 90 minutes on 2 cores when nothing else runs (the 20 epochs of
# linemod_cpu took 59 minutes; validation was still rising at the last), learning rate halved every 10 epochs
# as in the paper; the tested checkpoint is still the best on the 100 validation images.
#   fsnet-train +experiment=linemod model=fsnet_cpu_large +schedule=linemod_cpu_long
defaults:
  - linemod_cpu

trainer:
  max_epochs: 28
model:
  scheduler:
    step_size: 10
