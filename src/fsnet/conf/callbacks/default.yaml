model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  auto_insert_metric_name: false
  save_last: true
  save_top_k: 1
  monitor: val/score           # mean of exact IoU50 and 10deg10cm over the classes present
  mode: max
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 10
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
rng_state:
  _target_: fsnet.callbacks.RngStateCheckpoint
pose_images:
  _target_: fsnet.callbacks.PoseImageLogger
  every_n_epochs: 1
