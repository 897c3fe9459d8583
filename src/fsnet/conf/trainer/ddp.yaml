# Multi-GPU / multi-node through Lightning's DDP (set trainer.num_nodes for several machines).
defaults:
  - default
strategy: ddp
accelerator: gpu
devices: -1
num_nodes: 1
sync_batchnorm: true
use_distributed_sampler: true
