# @package _global_
# The demo dataset's test split (byte for byte: scenes, instances and frames are functions of the seed and
# their own indices) with a 5x larger training split over 16 instead of 4 instances per category, for the
# CPU schedules for quality (`data=synthetic_large`, `data=frames_large` read it; fsnet-train generates it there):
#   fsnet-synth +preset=demo_large root=data/synthetic_large  (2100 frames, ~650 MB)
defaults:
  - demo

train_frames: 2000
models:
  train_per_category: 16
