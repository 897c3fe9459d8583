# Per-object point samples from a NOCS-layout folder (NOCS-REAL by default).
# Root: `data.root=/path/to/NOCS` on the command line, or the environment variable FSNET_NOCS_ROOT.
# Validation: `val_frames` frames held out of the training list (whole scenes; see NocsDataModule), which
# choose the tested checkpoint; `val_split: test` takes them from the test split instead (for watching
# training only: a warning says so). Test: every test frame with the ground-truth boxes, or
# `test_boxes: detections` + `detections: file.json` (fsnet.formats.detections).
defaults:
  - points@test_points: test_time   # data/points/test_time.yaml
  - _self_

_target_: fsnet.data.nocs_datamodule.NocsDataModule
root: ${oc.env:FSNET_NOCS_ROOT,${paths.data_dir}/NOCS}
generate: null                 # a real dataset: never generated (fsnet-train names a missing root)
batch_size: 32
eval_batch_size: null          # null: batch_size
num_workers: 4
persistent_workers: true
pin_memory: false
seed: 0                        # seeds the deterministic val/test sampling
train_fraction: 1.0            # 0 < f <= 1: deterministic subset of the training images
subset_seed: 0
val_split: train               # train (held-out scenes) | test
val_frames: 100                # null: the whole split
test_boxes: gt                 # gt | detections
detections: null
match_iou: 0.5                 # 2D IoU for a detection to take a ground-truth instance's targets
intrinsics: null               # {fx, fy, cx, cy}; null: dataset_card.json's, else NOCS-REAL
group_by_frame: true           # objects of a frame in a row: each frame's PNGs decoded ~once per epoch
cache_frames: 1
drop_last: true

train_points:
  n_points: 1028               # the reference: 2000 (train) / 1500 (test); later work 1028
  cut: sphere                  # sphere (the paper) | slab (the reference code: |z - z_c| < r)
  sphere_factor: 1.0           # sphere radius = factor * diagonal of the category mean size
  slab_radius_mm: {default: 300, bottle: 400}
  min_cut_points: 50
  widen_factor: 1.5
  max_widen: 0
  centre: [random_object_point]   # as the reference: a random object point of the crop
  centre_window: 2
  min_object_points: 50        # fewer distinct object points: dropped (counted in batch["dropped"])
  jitter_scale: [0.9, 1.2]     # ground-truth box side lengths x U(0.9, 1.2); null: no jitter
  jitter_shift: 0.1            # box centre moves up to 10 % of the side

test_points:                   # data/points/test_time.yaml, with as many points and the same cut as training
  n_points: ${data.train_points.n_points}
  cut: ${data.train_points.cut}
  sphere_factor: ${data.train_points.sphere_factor}

augment:                       # training only; each switch alone
  deform: true                 # box-cage deformation: per-axis scale, taper for mug/bowl
  scale: [0.8, 1.2]
  taper: [-0.2, 0.2]
  taper_categories: [bowl, mug]
  rotate: true
  max_angle_deg: 15.0
  shift: true
  max_shift_mm: 10.0
  noise: true
  noise_std_mm: 2.0
