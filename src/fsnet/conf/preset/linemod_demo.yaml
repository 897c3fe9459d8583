# @package _global_
# The BOP default for fsnet's instance-level CPU schedule: the 13 LINEMOD-like objects (LINEMOD's ids and
# diameters, eggbox 10 and glue 11 symmetric) in table-top scenes of 4-7 objects plus clutter, LINEMOD's
# camera (640x480), 1200 train / 200 test images:  fsnet-synth +preset=linemod_demo
format: bop
root: ${paths.data_dir}/synthetic_linemod
train_frames: 1200
test_frames: 200
frames_per_scene: 10
camera:                   # LINEMOD (BOP camera.json of LM / LM-O)
  width: 640
  height: 480
  fx: 572.4114
  fy: 573.57043
  cx: 325.2611
  cy: 242.04899
scene:
  objects: [4, 7]
  distractors: [1, 3]
  camera_distance_m: [0.5, 1.1]
