# fsnet-eval: a trained FS-Net (and detector) on a NOCS-layout split, written as NOCS result files.
#   fsnet-eval pose_ckpt=PATH data.root=ROOT                          (ground-truth boxes, test split)
#   fsnet-eval pose_ckpt=PATH data.root=ROOT boxes=detector detector_ckpt=PATH
#   fsnet-eval pose_ckpt=PATH data.root=ROOT boxes=detections data.detections=FILE
#   fsnet-eval pose_ckpt=PATH data=nocs data.root=/path/to/NOCS out=eval/nocs_real
# The point settings and the sampling seed come from the pose checkpoint (fsnet.inference.checkpoint); the data
# group gives the folder (data.root), the camera (data.intrinsics; null: the checkpoint's, else the dataset
# card's, else NOCS-REAL's), the detections file and match_iou.
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic

task_name: eval
pose_ckpt: ???              # the FS-Net checkpoint (fsnet-train writes self-describing ones)
detector_ckpt: null         # the detector checkpoint, for boxes=detector
split: test                 # test | train
boxes: gt                   # gt | detector | detections (data.detections=FILE)
out: ${hydra:runtime.output_dir}   # results/, metrics.json, timing.json, curves.png, poses/
draw_frames: 8              # overlay pictures of the first K frames (0: none)
device: cpu                 # where the networks run (cpu, cuda)
fuse: true                  # the networks' fused_for_inference() copies (BatchNorm folded; same outputs)
threads: null               # torch CPU threads (null: torch's default)
retain_freed_memory: true   # glibc malloc keeps freed memory: large tensors stop page-faulting (fsnet.utils.allocator)
progress: null              # progress bar; null = only on a terminal
