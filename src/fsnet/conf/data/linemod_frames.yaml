# Whole RGB frames with the 2D boxes of the objects of a BOP folder, for the YOLOv3 detector: the synthetic
# LINEMOD-like data by default (generated as in data/linemod_synthetic.yaml); `data.root=/path/to/lm
# data.train_split=train_pbr data.generate=null` for LINEMOD. The same classes, images and instances as
# data=linemod, so the detector's test detections are the pose network's test boxes:
#   fsnet-train +experiment=detector_tiny data=linemod_frames
#   fsnet-train +experiment=linemod train=false ckpt_path=... data.test_boxes=detections data.detections=...
defaults:
  - frames
  - _self_

_target_: fsnet.data.linemod_frame_datamodule.LinemodFrameDataModule
root: ${paths.data_dir}/synthetic_linemod
generate:
  preset: linemod_demo
  overrides: []
objects: [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]
train_split: train
test_split: test
test_targets: test_targets_bop19.json
min_visib_fract: 0.1
continuous_steps: 36
