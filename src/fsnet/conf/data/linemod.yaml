# Per-object point samples from a BOP folder, instance level: LINEMOD (LM) as the BOP benchmark distributes it
# (real test images, physically based training renders train_pbr). Root: `data.root=/path/to/lm` on the command
# line, or the environment variable FSNET_LINEMOD_ROOT. The classes are the objects (their own sizes and
# symmetries from models/models_info.json); validation holds whole training scenes out of training; the test
# scores the instances of test_targets_bop19.json with ADD(-S) (docs/evaluation.md). `test_boxes: detections`
# + `detections: file.json` tests on a detector's boxes (class_id = obj_id; frame = test/SSSSSS/IIIIII).
defaults:
  - points@test_points: test_time   # data/points/test_time.yaml
  - _self_

_target_: fsnet.data.linemod_datamodule.LinemodDataModule
root: ${oc.env:FSNET_LINEMOD_ROOT,${paths.data_dir}/lm}
generate: null                 # a real dataset: never generated (fsnet-train names a missing root)
objects: [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]   # the papers' 13 (no bowl 3, no cup 7)
train_split: train_pbr
test_split: test
test_targets: test_targets_bop19.json   # null: every visible test instance
min_visib_fract: 0.1           # training / validation instances at least this visible
continuous_steps: 36           # a continuous symmetry about an axis other than the model's y: 36 discrete turns
evaluation: add                # ADD(-S) accuracy (< 0.1 diameter) per object and the mean; AUC up to 10 cm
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
group_by_frame: true           # objects of an image in a row: each image's PNGs decoded ~once per epoch
cache_frames: 1
drop_last: true

train_points:                  # as data/nocs.yaml; the sphere radius is factor * the object's diameter
  n_points: 1028
  cut: sphere
  sphere_factor: 1.0
  slab_radius_mm: {default: 300}
  min_cut_points: 50
  widen_factor: 1.5
  max_widen: 0
  centre: [random_object_point]
  centre_window: 2
  min_object_points: 50
  jitter_scale: [0.9, 1.2]
  jitter_shift: 0.1

test_points:                   # data/points/test_time.yaml, with as many points and the same cut as training
  n_points: ${data.train_points.n_points}
  cut: ${data.train_points.cut}
  sphere_factor: ${data.train_points.sphere_factor}

augment:                       # training only; as data/nocs.yaml, nothing tapered (no bowls or mugs here)
  deform: true
  scale: [0.8, 1.2]
  taper: [-0.2, 0.2]
  taper_categories: []
  rotate: true
  max_angle_deg: 15.0
  shift: true
  max_shift_mm: 10.0
  noise: true
  noise_std_mm: 2.0
