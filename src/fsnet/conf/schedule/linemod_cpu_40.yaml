# @package _global_
# linemod_cpu_long continued to 40 epochs, about 85 minutes on 2 cores when nothing else runs (validation was
# still rising at its 28th epoch); the first 28 epochs are linemod_cpu_long's, so ckpt_path= on its
# last.ckpt continues that run exactly.
#   fsnet-train +experiment=linemod model=fsnet_cpu_large +schedule=linemod_cpu_40
defaults:
  - linemod_cpu_long

trainer:
  max_epochs: 40
