# FS-Net's residual part alone (translation and size residual PointNet) at the paper's widths, the residual part of
# model=fsnet: trained by +experiment=residual, its checkpoint combines with a model=fsnet shape checkpoint.
_target_: fsnet.models.residual_module.ResidualModule
shape_ckpt: null            # a pose checkpoint: its predicted masks and rotations (frozen); null: ground-truth masks,
                            # no rotation (translation and size errors only)
points_source: auto         # auto (shape with shape_ckpt, else gt) | gt (ground-truth mask, an oracle at test) | shape
rotation_method: svd        # the shape network's rotation from its two vectors (as model=fsnet's)
rotation_green_weight: 0.5  # green's confidence in that fit, red's 1 minus it (0.5: alike, the reference); test time

net:
  _target_: fsnet.models.components.residual_net.ResidualNet
  res_widths: [128, 256, 512]
  res_fc_widths: [256, 128]
  res_dropout: 0.2
  num_head_points: 1000
  metric_output_unit: 0.1

loss:
  _target_: fsnet.models.losses.ResidualLoss
  translation: 1.0
  size: 1.0

optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
  weight_decay: 0.0

scheduler:
  _target_: torch.optim.lr_scheduler.StepLR
  _partial_: true
  step_size: 10             # epochs
  gamma: 0.5
