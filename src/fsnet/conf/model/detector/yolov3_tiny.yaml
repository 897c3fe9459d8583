# YOLOv3-tiny (two scales), laid out as Darknet's yolov3-tiny.cfg (yolov3-tiny.weights load the same way).
# ~8.7 M parameters; the CPU variant. Anchors from k-means on the training boxes.
defaults:
  - detector/yolov3@_here_
  - _self_

anchors_from_data: true
net:
  stem: 16
  stages:
    - [32, 0, maxpool]
    - [64, 0, maxpool]
    - [128, 0, maxpool]
    - [256, 0, maxpool]      # stride 16
    - [512, 0, maxpool]
    - [1024, 0, maxpool1]    # stride 32 (stride-1 pool)
  taps: [3, 5]
  heads:
    - convs: [[1, 256]]
      head: [[3, 512]]
      lateral: 128
    - convs: []
      head: [[3, 256]]
      lateral: null
  anchors: null              # Darknet's (10,14) (23,27) (37,58) (81,82) (135,169) (344,319) at 416 px, if wanted
loss:
  obj_balance: {16: 1.0, 32: 0.4}
