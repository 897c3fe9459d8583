# @package _global_
# The CPU variant of the 2D detector: YOLOv3-tiny, k-means anchors from the training boxes.
#   fsnet-train +experiment=detector_tiny +schedule=detector_long_cpu
defaults:
  - override /data: frames
  - override /model: detector/yolov3_tiny
  - override /callbacks: detector

task_name: detector_tiny
data:
  image_size: [480, 640]
trainer:
  max_epochs: 100
