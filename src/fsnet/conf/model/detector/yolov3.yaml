# YOLOv3 (Darknet-53, three scales), laid out as Darknet's yolov3.cfg so that COCO's yolov3.weights load
# (model.darknet_weights=/path/yolov3.weights; the 80-class output layers are skipped). ~61.5 M parameters.
_target_: fsnet.models.detector_module.DetectorModule
darknet_weights: null        # a Darknet .weights file to start from (COCO yolov3.weights, darknet53.conv.74)
anchors_from_data: false     # true: k-means anchors from the training boxes at fit start (replacing net.anchors)
init_biases: true            # objectness/class biases start at a prior (YOLOv5); off when loading weights helps
conf_threshold: 0.001        # evaluation: keep every box above this score (mAP needs the low-score tail)
iou_threshold: 0.6           # per-class NMS
max_detections: 100
pre_nms_topk: 3000
detections_file: null        # the test's detections JSON (null: <run dir>/detections_test.json), the input of
                             # the pose network on detector boxes: data.test_boxes=detections data.detections=...
detections_min_score: 0.1    # lower-scored boxes stay out of that file (the mAP counts them all)

net:
  _target_: fsnet.models.components.yolo.YOLOv3
  num_classes: 6
  stem: 32
  stages:                    # [width, residual blocks, downsample]
    - [64, 1, conv]
    - [128, 2, conv]
    - [256, 8, conv]         # stride 8
    - [512, 8, conv]         # stride 16
    - [1024, 4, conv]        # stride 32
  taps: [2, 3, 4]
  heads:                     # coarsest first: [kernel, width] convolutions
    - convs: [[1, 512], [3, 1024], [1, 512], [3, 1024], [1, 512]]
      head: [[3, 1024]]
      lateral: 256
    - convs: [[1, 256], [3, 512], [1, 256], [3, 512], [1, 256]]
      head: [[3, 512]]
      lateral: 128
    - convs: [[1, 128], [3, 256], [1, 128], [3, 256], [1, 128]]
      head: [[3, 256]]
      lateral: null
  anchors_per_scale: 3
  anchors:                   # Darknet's COCO anchors at 416 px, finest scale first (w, h pixels)
    - [[10, 13], [16, 30], [33, 23]]
    - [[30, 61], [62, 45], [59, 119]]
    - [[116, 90], [156, 198], [373, 326]]

loss:
  _target_: fsnet.models.components.yolo_loss.YoloLoss
  box: 0.05
  obj: 1.0
  cls: 0.5
  obj_balance: {8: 4.0, 16: 1.0, 32: 0.4}
  assign: ratio              # ratio (YOLOv4/v5: every anchor within anchor_ratio, plus the best) | best (YOLOv3)
  anchor_ratio: 4.0
  box_loss: giou             # giou | mse (YOLOv3's offset/log-size regression)
  obj_iou_target: true
  label_smoothing: 0.0

optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 0.001
  weight_decay: 0.0005

scheduler:                   # stepped every optimisation step
  _target_: fsnet.models.lr_schedules.warmup_cosine
  _partial_: true
  total_steps: null          # null: the trainer's estimated steps (filled by the module)
  warmup_fraction: 0.05
  final_factor: 0.01
