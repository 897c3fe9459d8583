# @package _global_
# A small dataset to try the pipeline end to end: fsnet-synth +preset=demo
# 500 frames (50 scenes of 10 views), ~160 MB; generation time: docs/experiment_log.md.
train_frames: 400
test_frames: 100
frames_per_scene: 10
models:
  train_per_category: 4
  test_per_category: 2
