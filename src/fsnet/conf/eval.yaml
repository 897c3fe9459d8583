# fsnet-eval: a trained FS-Net (and detector) on a test split. The data config's DataModule class picks the
# evaluation (fsnet.cli.eval.EVALUATIONS):
#   NOCS-layout data (data=synthetic, nocs): NOCS result files results/*.pkl, metrics.json (NOCS mAP), curves.png
#   BOP data (data=linemod_synthetic, linemod): results.csv (BOP results, t in mm), metrics.json (ADD(-S), what
#     fsnet-score --bop ROOT results.csv writes); the test targets (data.test_targets) of the checkpoint's objects
# and both: timing.json, poses/*.png.
#   fsnet-eval pose_ckpt=PATH data.root=ROOT                          (ground-truth boxes, test split)
#   fsnet-eval pose_ckpt=PATH data.root=ROOT boxes=detector detector_ckpt=PATH
#   fsnet-eval pose_ckpt=PATH data.root=ROOT boxes=detections data.detections=FILE
#   fsnet-eval pose_ckpt=PATH data=nocs data.root=/path/to/NOCS out=eval/nocs_real
#   fsnet-eval pose_ckpt=PATH data=linemod_synthetic                  (or data=linemod data.root=/path/to/lm)
# The point settings and the sampling seed come from the pose checkpoint (fsnet.inference.checkpoint); the data
# group gives the folder (data.root), the camera (NOCS: data.intrinsics; null: the checkpoint's, else the dataset
# card's, else NOCS-REAL's; BOP: each image's cam_K), the detections file and match_iou.
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic

task_name: eval
pose_ckpt: ???              # the FS-Net checkpoint (fsnet-train writes self-describing ones)
detector_ckpt: null         # the detector checkpoint, for boxes=detector
split: test                 # test | train (NOCS); BOP data: test (data.test_split, the targets')
boxes: gt                   # gt | detector | detections (data.detections=FILE)
out: ${hydra:runtime.output_dir}   # results/ | results.csv, metrics.json, timing.json, curves.png (NOCS), poses/
draw_frames: 8              # overlay pictures of the first K frames (0: none)
test_time:                  # the pose checkpoint's choices that change no weight, replaced where not null
  sphere_factor: null       # the sphere cut's radius / the class's diameter
  seg_threshold: null       # object probability above which a point goes to the heads
  rotation_green_weight: null   # green's confidence in the rotation fit (red's: 1 minus it)
  num_head_points: null     # how many segmented points the heads see (max-pooled: above the object's, all)
  icp_iterations: null      # ICP steps against the object's model after the network (0: off; BOP data only)
  icp_keep_fraction: null   # share of each object's closest point pairs ICP fits (trimmed ICP)
  icp_yaw_steps: null       # also start ICP turned about the estimate's y axis, this many steps each way (0: one start)
  icp_yaw_step_deg: null    # the angle between those starts
  icp_select_after: null    # several starts: each runs this many steps, then only the best goes on (0: all run all)
  icp_gate_start: null      # pairs farther apart (metres) left out of ICP's first step, the gate shrinking to...
  icp_gate_end: null        # ...this at its last (icp_gate_start 0: no gate)
  icp_inlier_distance: null # several starts: keep the one with the most object points this close (metres) to the
                            # model (0: the smallest mean distance)
  icp_symmetric: null       # also refine the objects evaluated with ADD-S (any symmetry)
  centre: null              # the sphere cut's centre: sources tried in order, e.g. [box_median]
device: cpu                 # where the networks run (cpu, cuda)
fuse: true                  # the networks' fused_for_inference() copies (BatchNorm folded; same outputs)
precision: float32          # the networks' number format: float32 | bfloat16 (faster where the CPU has
                            # AVX512-BF16; results move slightly, docs/inference.md)
threads: null               # torch CPU threads (null: torch's default)
retain_freed_memory: true   # glibc malloc keeps freed memory: large tensors stop page-faulting (fsnet.utils.allocator)
progress: null              # progress bar; null = only on a terminal
