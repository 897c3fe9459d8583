# fsnet-train: FS-Net shape network on per-object point samples.
#   fsnet-train +experiment=med5                     (synthetic default data, generated when missing)
#   fsnet-train data=nocs data.root=/path/to/NOCS    (real NOCS-REAL)
#   fsnet-train -m +experiment=med1,med2,med3,med4,med5
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic
  - model: fsnet
  - trainer: cpu
  - callbacks: default
  - logger: tensorboard
  - debug: null

task_name: train
seed: 42
train: true
test: true                  # evaluate on the test split after training (the weights test_ckpt names)
test_ckpt: best             # best: the best checkpoint by the monitored metric (else the final weights); last: the final weights
ckpt_path: null             # resume training from this checkpoint (e.g. .../checkpoints/last.ckpt)
requires_module: null       # an experiment's LightningModule (model._target_): fsnet-train refuses another model=
retain_freed_memory: true   # glibc malloc keeps freed memory: large tensors stop page-faulting (fsnet.utils.allocator)
