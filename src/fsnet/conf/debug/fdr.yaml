# @package _global_
# One batch of train/val/test, no checkpoints or loggers: a smoke test of the whole loop.
trainer:
  fast_dev_run: true
  accelerator: cpu
  devices: 1
