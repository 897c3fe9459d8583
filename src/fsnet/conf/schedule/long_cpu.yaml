# @package _global_
# A longer CPU schedule (about 16 minutes on 2 cores with the demo data): the demo settings for 18 epochs,
# learning rate halved every 6 epochs. fsnet-train +experiment=med5 +schedule=long_cpu
defaults:
  - demo_cpu

trainer:
  max_epochs: 18
model:
  scheduler:
    step_size: 6
