_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: 50
accelerator: cpu
devices: 1
deterministic: false
log_every_n_steps: 10
check_val_every_n_epoch: 1
