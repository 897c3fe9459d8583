# @package _global_
# Sized like NOCS-REAL: 4300 train / 2750 test frames and 3 train + 3 test instances per category.
# Scenes hold 25 views each (NOCS-REAL has 7 + 6 long sequences), for more arrangements.
#   fsnet-synth +preset=nocs_like
train_frames: 4300
test_frames: 2750
frames_per_scene: 25
models:
  train_per_category: 3
  test_per_category: 3
