# fsnet-synth: synthetic RGB-D frames in the NOCS-REAL layout, with the preprocessed label pickles, or
# (format=bop) in the BOP layout of LINEMOD.
#
#   fsnet-synth                                  # -> ${paths.data_dir}/synthetic (data/ or $FSNET_DATA)
#   fsnet-synth +preset=demo                     # a few hundred frames in about a minute on 2 cores
#   fsnet-synth +preset=nocs_like workers=8      # NOCS-REAL sized: 4300 train / 2750 test frames
#   fsnet-synth +preset=linemod_demo             # BOP layout, 13 LINEMOD-like objects -> .../synthetic_linemod
#   fsnet-synth +preset=linemod_like             # the same objects, LINEMOD-sized splits
#   fsnet-synth root=/tmp/syn train_frames=100 test_frames=20 camera.width=320 camera.height=240
#   fsnet-synth effects=false                    # clean depth (only quantised to mm)
#   fsnet-synth sensor.noise=false sensor.blob_dropout=true
#   fsnet-synth resume=true                      # complete an interrupted run (same config)
#
# The values mirror the defaults of fsnet.synth.config.SynthConfig (a test keeps the two in sync);
# the docstrings of SynthConfig, SceneConfig and DepthSensorConfig explain every key.
defaults:
  - _self_
  - paths: default
  - hydra: default

task_name: synth

# Run control (not part of the dataset's identity; the dataset card leaves them out).
root: ${paths.data_dir}/synthetic
overwrite: false    # replace a dataset fsnet-synth wrote before (never deletes anything else)
resume: false       # keep the complete frames of an interrupted run, write the rest
workers: null       # processes; null = every available core
progress: null      # tqdm bar; null = only on a terminal

format: nocs              # nocs (category level, NOCS-REAL layout) | bop (instance level, BOP layout)
seed: 0
train_frames: 1000
test_frames: 250
frames_per_scene: 20      # viewpoints of one arrangement (scene_K), as in NOCS-REAL
categories: [bottle, bowl, camera, can, laptop, mug]

models:
  train_per_category: 8   # procedural instances; test scenes only use the test instances
  test_per_category: 3
  train_dir: null         # or a folder <dir>/<category>/*.obj|*.ply of your own meshes
  test_dir: null

bop:                      # format=bop only
  objects: [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]   # procedural LINEMOD-like objects (LM's ids)
  models_dir: null        # or a folder of your meshes obj_OOOOOO.ply|.obj (BOP model names)
  models_unit_m: 0.001    # metres per unit of those meshes (BOP models are in mm)
  depth_scale: 1.0        # mm per depth PNG unit (LINEMOD 1.0; most other BOP data sets 0.1)
  min_visib_fract: 0.1    # test_targets_bop19.json: test instances at least this visible
  symmetry_tolerance: 0.01  # models_info symmetries: largest surface distance, fraction of the diameter

camera:                   # intrinsics null = NOCS-REAL's, scaled to the image size
  width: 640
  height: 480
  fx: null
  fy: null
  cx: null
  cy: null

scene:
  objects: [3, 6]                 # annotated objects per scene
  distinct_categories: true
  distractors: [0, 3]             # unannotated clutter (background in the mask)
  distractor_size_m: [0.05, 0.16]
  scale_jitter: 0.15              # diagonal = category mean-size diagonal * U(1 - j, 1 + j)
  tilt_prob: 0.1
  tilt_deg: [5.0, 20.0]
  lying_prob: 0.15
  lying_categories: [bottle, can, mug]
  gap_m: 0.01
  place_radius_m: 0.25
  packing: 0.35
  placement_tries: 200
  table_margin_m: [0.1, 0.6]
  camera_distance_m: [0.4, 1.2]
  camera_elevation_deg: [20.0, 75.0]
  camera_roll_deg: 10.0
  target_jitter_m: 0.08
  target_height_m: [0.0, 0.08]
  camera_clearance_m: 0.1

effects: true             # false: no sensor effects at all (overrides the switches below)
sensor:
  noise: true
  noise_a_mm: 1.0
  noise_b_mm_per_m2: 1.5
  edge_dropout: true
  edge_threshold_m: 0.01
  edge_threshold_rel: 0.02
  edge_width_px: 1
  edge_drop_prob: 0.6
  edge_include_missing: true
  grazing_dropout: true
  grazing_max_angle_deg: 80.0
  grazing_drop_prob: 1.0
  blob_dropout: false
  blob_mean_count: 1.0
  blob_radius_px: [2.0, 8.0]
  range_clip: true
  min_range_m: 0.1
  max_range_m: 6.0

min_visible_px: 150       # objects with fewer visible pixels are not annotated
view_tries: 10            # viewpoints drawn per frame until one shows an annotated object
handle_min_px: 20         # visible handle pixels for handle_visibility = 1
color_noise_std: 0.0      # 8-bit levels (noise makes colour PNGs ~10x larger and slower)
smooth_shading: true
crease_angle_deg: 40.0
write_coord: true         # NNNN_coord.png NOCS maps
