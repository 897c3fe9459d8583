# @package _global_
# The compute budget of the instance-level CPU run, at most about 90 minutes on 2 cores: demo_cpu's batches
# (16) and points (512, 256 into the heads), 20 epochs on the synthetic LINEMOD-like default (~5000 training
# instances per epoch: 0.5-1.0 s per batch on 2 cores, depending on what else runs), learning rate halved
# every 7 epochs; 100 held-out training images (whole scenes) validate and choose the tested checkpoint.
#   fsnet-train +experiment=linemod model=fsnet_cpu_large +schedule=linemod_cpu
defaults:
  - demo_cpu

data:
  val_frames: 100
trainer:
  max_epochs: 20
model:
  scheduler:
    step_size: 7
