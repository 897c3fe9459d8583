# @package _global_
# The short CPU run of `make demo`: FS-Net at 1/4 width on 512 points, a few epochs on the demo data.
# Two choices are not the paper's. A/B on this schedule (2026-12-15, exact IoU50 / 10deg10cm, ground-truth
# boxes; one run each, so a few points are noise): paper weights, heads on the ground-truth mask 36.3 / 21.2;
# segmentation weight 0.01 48.1 / 28.7; heads on the predicted mask and segmentation weight 0.01 54.9 / 30.0,
# 0.1 58.3 / 31.9, 1.0 53.1 / 33.0.
defaults:
  - override /model: fsnet_small

data:
  batch_size: 16
  num_workers: 2
  val_frames: 20
  train_points:
    n_points: 512
model:
  heads_on_gt_mask: false   # the heads learn on the predicted mask they get at test time (A/B above)
  net:
    num_head_points: 256
  loss:
    rot: 0.01        # the paper's 0.001 needs its 50 epochs; a short run needs the rotation signal sooner
    seg: 0.1         # the mask sets the centroid the translation is measured from (A/B above)
  scheduler:
    step_size: 4
trainer:
  max_epochs: 6
  log_every_n_steps: 5
