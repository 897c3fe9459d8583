# @package _global_
# The compute budget of the instance-level CPU run (about 90 minutes on 2 cores): demo_cpu's batches and point
# counts, EPOCHS epochs on the synthetic LINEMOD-like default, learning rate halved every STEP. The test after
# training uses the final weights (test_ckpt: last).
#   fsnet-train +experiment=linemod model=fsnet_cpu_large +schedule=linemod_cpu
defaults:
  - demo_cpu

data:
  val_frames: 100
trainer:
  max_epochs: 30
model:
  scheduler:
    step_size: 10
test_ckpt: last
