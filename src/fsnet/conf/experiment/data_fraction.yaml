# @package _global_
# The paper's data-fraction study as one sweep: Med5 on 20..100 % of the training images, with and without the
# online deformation (10 runs). Collect it with fsnet-report --layout fraction.
#   fsnet-train -m +experiment=data_fraction
#   fsnet-train -m +experiment=data_fraction model=fsnet_cpu +schedule=demo_cpu seed=1,2   (CPU, 2 seeds)
defaults:
  - med5

task_name: data_fraction
hydra:
  sweeper:
    params:
      data.train_fraction: 0.2,0.4,0.6,0.8,1.0
      data.augment.deform: true,false
