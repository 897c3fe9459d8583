# FS-Net at 1/4 width with the deviations that make short CPU schedules learn (docs/design_decisions.md;
# their A/B runs are in docs/experiment_log.md). Not the paper's: the heads train on the predicted mask they get
# at test time, and the segmentation and rotation weights are larger (the paper's 0.001 needs its 50 epochs).
defaults:
  - fsnet_small
  - _self_

heads_on_gt_mask: false
loss:
  seg: 0.1
  rot: 0.01
