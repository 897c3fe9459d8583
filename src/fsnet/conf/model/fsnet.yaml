# FS-Net at the paper's widths (6.8 M parameters; the paper quotes about 7.4 M).
# Med5 of the ablation table.
_target_: fsnet.models.fsnet_module.FSNetModule
rotation_method: svd        # svd (reference code) | orthogonal (GPV-Pose style)
rotation_green_weight: 0.5  # green's confidence in that fit, red's 1 minus it (0.5: alike, the reference); test time
heads_on_gt_mask: true      # training: rotation/residual heads on the ground-truth object points (false: on the
                            # predicted mask, as at test time; the CPU schedules do that)
shape_ckpt: null            # a pose checkpoint whose shape part (encoder, seg/recon, rotation) starts the network
residual_ckpt: null         # a residual checkpoint (+experiment=residual) whose residual part starts the network
                            # (both: the two-stage recipe's combination, README "Two stages")
icp_iterations: 0           # test time, instance-level data only: ICP steps against the object's model after the
                            # network (0: off, the paper; fsnet.geometry.icp)
icp_keep_fraction: 1.0      # share of each object's closest point pairs fitted per step (trimmed ICP)
icp_yaw_steps: 0            # also start ICP turned about the estimate's y axis, this many steps each way
icp_yaw_step_deg: 30.0      # the angle between those starts
icp_select_after: 0         # several starts: each runs this many steps, then only the best goes on (0: all run all)
icp_gate_start: 0.0         # pairs farther apart (metres) left out of ICP's first step (0: no gate), the gate
icp_gate_end: 0.01          # shrinking geometrically to this at its last step
icp_inlier_distance: 0.0    # several starts: keep the one with the most object points this close (metres) to the
                            # model (0: the one with the smallest mean distance)
icp_symmetric: true         # also refine the objects evaluated with ADD-S (any symmetry)
icp_model_points: 2000      # points per model surface ICP fits

net:
  _target_: fsnet.models.components.fsnet_net.FSNet
  encoder: 3dgc             # 3dgc | pointnet (G2L baseline)
  rotation_head: decoupled  # decoupled (green + red, DR) | g2l (8 box corners)
  encoder_widths: [128, 128, 256, 256, 512]
  supports: 7
  neighbors: 10
  pool_rate: 4
  pool_neighbors: 4
  train_pool_sampling: random
  eval_pool_sampling: stride
  seg_widths: [512, 512]
  rot_widths: [1024, 256]
  rot_fc_width: 256
  rot_dropout: 0.2
  res_widths: [128, 256, 512]
  res_fc_widths: [256, 128]
  res_dropout: 0.2
  num_head_points: 1000
  metric_output_unit: 0.1   # metres per output unit of recon points and residuals (decimetres; 1: metres)
  rot_coords: false         # true: rotation decoders also see the centred, RMS-normalised point coordinates
  seg_threshold: 0.5        # test time: object probability above which a point goes to the heads
  kernel_backend: auto      # fsnet.ops.backend: 3DGC neighbour max, kNN, nearest, heads' gathers: auto (compiled CPU
                            # kernels if they build) | native | torch

loss:
  _target_: fsnet.models.losses.FSNetLoss
  seg: 0.001
  rec: 1.0                  # 0: no observed-point reconstruction (OPR off)
  rot: 0.001
  res: 1.0
  red_weight: 1.0           # lambda_r for asymmetric objects (0 for circularly symmetric ones)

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
