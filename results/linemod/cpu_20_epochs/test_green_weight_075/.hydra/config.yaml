task_name: linemod
seed: 42
train: false
test: true
test_ckpt: best
ckpt_path: /work/runs/logs/linemod_cpu20/checkpoints/epoch_019.ckpt
requires_module: null
retain_freed_memory: true
paths:
  data_dir: ${oc.env:FSNET_DATA,data}
  log_dir: ${oc.env:FSNET_LOGS,logs}
  output_dir: ${hydra:runtime.output_dir}
data:
  test_points:
    slab_radius_mm:
      default: 400
    min_cut_points: 50
    widen_factor: 1.5
    max_widen: 3
    centre:
    - detection
    - box_centre
    - box_median
    centre_window: 2
    min_object_points: 0
    jitter_scale: null
    jitter_shift: 0.0
    n_points: ${data.train_points.n_points}
    cut: ${data.train_points.cut}
    sphere_factor: ${data.train_points.sphere_factor}
  _target_: fsnet.data.linemod_datamodule.LinemodDataModule
  root: ${paths.data_dir}/synthetic_linemod
  generate:
    preset: linemod_demo
    overrides: []
  objects:
  - 1
  - 2
  - 4
  - 5
  - 6
  - 8
  - 9
  - 10
  - 11
  - 12
  - 13
  - 14
  - 15
  train_split: train
  test_split: test
  test_targets: test_targets_bop19.json
  min_visib_fract: 0.1
  continuous_steps: 36
  evaluation: add
  batch_size: 16
  eval_batch_size: null
  num_workers: 2
  persistent_workers: true
  pin_memory: false
  seed: 0
  train_fraction: 1.0
  subset_seed: 0
  val_split: train
  val_frames: 100
  test_boxes: gt
  detections: null
  match_iou: 0.5
  group_by_frame: true
  cache_frames: 1
  drop_last: true
  train_points:
    n_points: 512
    cut: sphere
    sphere_factor: 1.0
    slab_radius_mm:
      default: 300
    min_cut_points: 50
    widen_factor: 1.5
    max_widen: 0
    centre:
    - random_object_point
    centre_window: 2
    min_object_points: 50
    jitter_scale:
    - 0.9
    - 1.2
    jitter_shift: 0.1
  augment:
    deform: true
    scale:
    - 0.8
    - 1.2
    taper:
    - -0.2
    - 0.2
    taper_categories: []
    rotate: true
    max_angle_deg: 15.0
    shift: true
    max_shift_mm: 10.0
    noise: true
    noise_std_mm: 2.0
model:
  _target_: fsnet.models.fsnet_module.FSNetModule
  rotation_method: svd
  rotation_green_weight: 0.75
  heads_on_gt_mask: false
  shape_ckpt: null
  residual_ckpt: null
  net:
    _target_: fsnet.models.components.fsnet_net.FSNet
    encoder: 3dgc
    rotation_head: decoupled
    encoder_widths:
    - 32
    - 32
    - 64
    - 64
    - 128
    supports: 7
    neighbors: 10
    pool_rate: 4
    pool_neighbors: 4
    train_pool_sampling: random
    eval_pool_sampling: stride
    seg_widths:
    - 128
    - 128
    rot_widths:
    - 256
    - 64
    rot_fc_width: 64
    rot_dropout: 0.2
    res_widths:
    - 128
    - 256
    - 512
    res_fc_widths:
    - 256
    - 128
    res_dropout: 0.2
    num_head_points: 256
    metric_output_unit: 0.1
    rot_coords: true
    seg_threshold: 0.5
    kernel_backend: auto
  loss:
    _target_: fsnet.models.losses.FSNetLoss
    seg: 0.1
    rec: 1.0
    rot: 0.01
    res: 1.0
    red_weight: 1.0
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 0.001
    weight_decay: 0.0
  scheduler:
    _target_: torch.optim.lr_scheduler.StepLR
    _partial_: true
    step_size: 7
    gamma: 0.5
trainer:
  _target_: lightning.pytorch.Trainer
  default_root_dir: ${paths.output_dir}
  max_epochs: 20
  accelerator: cpu
  devices: 1
  deterministic: false
  log_every_n_steps: 5
  enable_progress_bar: true
  check_val_every_n_epoch: 1
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  num_sanity_val_steps: 2
  max_steps: -1
  gradient_clip_val: null
callbacks:
  model_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: epoch_{epoch:03d}
    auto_insert_metric_name: false
    save_top_k: 1
    monitor: val/score
    mode: max
  last_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${..model_checkpoint.dirpath}
    filename: last
    save_top_k: 1
    monitor: null
    enable_version_counter: false
  progress_bar:
    _target_: lightning.pytorch.callbacks.TQDMProgressBar
    refresh_rate: 10
  lr_monitor:
    _target_: lightning.pytorch.callbacks.LearningRateMonitor
    logging_interval: epoch
  rng_state:
    _target_: fsnet.callbacks.RngStateCheckpoint
  signal_stop:
    _target_: fsnet.callbacks.SignalStop
    checkpoint_filename: ${..last_checkpoint.filename}
  pose_images:
    _target_: fsnet.callbacks.PoseImageLogger
    every_n_epochs: 1
    num_objects: 8
logger:
  tensorboard:
    _target_: lightning.pytorch.loggers.TensorBoardLogger
    save_dir: ${paths.output_dir}/tensorboard
    name: null
    default_hp_metric: false
