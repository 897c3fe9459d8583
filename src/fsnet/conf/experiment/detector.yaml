# @package _global_
# The 2D detector: YOLOv3 (Darknet-53) on whole frames at 640x480 (no resize for NOCS images).
#   fsnet-train +experiment=detector model.darknet_weights=/path/to/yolov3.weights trainer=gpu
defaults:
  - override /data: frames
  - override /model: detector/yolov3
  - override /callbacks: detector

task_name: detector
data:
  image_size: [480, 640]
trainer:
  max_epochs: 100
