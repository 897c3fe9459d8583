model_checkpoint:              # the best epoch by the monitored metric (tested after training)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  auto_insert_metric_name: false
  save_top_k: 1
  monitor: val/score           # mean of exact IoU50 and 10deg10cm over the classes present
  mode: max
last_checkpoint:               # last.ckpt after every epoch, what ckpt_path=... resumes from (Lightning's
  _target_: lightning.pytorch.callbacks.ModelCheckpoint   # save_last writes it only when the best improves)
  dirpath: ${..model_checkpoint.dirpath}   # one checkpoint folder: set model_checkpoint.dirpath to move both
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
signal_stop:                   # SIGTERM / SIGINT: last_checkpoint's file at the next step, then stop (no test;
  _target_: fsnet.callbacks.SignalStop                    # exit status 128 + signal, resume with ckpt_path=)
  checkpoint_filename: ${..last_checkpoint.filename}
pose_images:
  _target_: fsnet.callbacks.PoseImageLogger
  every_n_epochs: 1
  num_objects: 8               # objects of the first validation batch drawn
