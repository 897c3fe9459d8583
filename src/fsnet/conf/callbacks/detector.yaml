# Callbacks of the detector experiments: checkpoints by validation mAP@0.5, pictures of detections.
defaults:
  - default
  - _self_

model_checkpoint:
  monitor: val/map_50
  mode: max
pose_images: null
detection_images:
  _target_: fsnet.callbacks.DetectionImageLogger
  every_n_epochs: 1
  min_score: 0.25
  num_images: 4                # images of the first validation batch drawn
