# @package _global_
# The BOP default at a larger size for longer (GPU) schedules: the objects, scenes and camera of
# linemod_demo with 4000 train / 1000 test images of 20 views per scene:  fsnet-synth +preset=linemod_like
defaults:
  - linemod_demo

root: ${paths.data_dir}/synthetic_linemod_like
train_frames: 4000
test_frames: 1000
frames_per_scene: 20
