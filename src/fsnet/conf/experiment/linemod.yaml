# @package _global_
# FS-Net instance level on LINEMOD in BOP format: every object its own class (one-hot over the 13 objects), its own
# size, ADD(-S) at test (docs/evaluation.md). The synthetic LINEMOD-like default, generated when missing;
# `data=linemod data.root=/path/to/lm` for the real one.
#   fsnet-train +experiment=linemod
#   fsnet-train +experiment=linemod model=fsnet_cpu +schedule=linemod_cpu     (the documented CPU run)
defaults:
  - override /data: linemod_synthetic

task_name: linemod
model:
  net:
    encoder: 3dgc
    rotation_head: decoupled
