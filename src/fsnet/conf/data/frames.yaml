# Whole RGB frames with their 2D boxes for the YOLOv3 detector, from a NOCS-layout folder (the synthetic data
# by default; `data.root=/path/to/NOCS` for NOCS-REAL). Frames are letterboxed to `image_size`; training
# frames get one random affine (flip, zoom, shift) and an HSV jitter (fsnet.data.components.image_augment).
# Validation: `val_frames` frames held out of the training list (whole scenes; fsnet.data.components.splits);
# `val_split: test` watches the test split instead (with a warning). Test / predict: every test frame.
# Generation of the synthetic default as in data/synthetic.yaml.
_target_: fsnet.data.nocs_frame_datamodule.NocsFrameDataModule
root: ${paths.data_dir}/synthetic
generate:                      # fsnet-train generates the synthetic default into an absent or empty root
  preset: demo
  overrides: []
image_size: [480, 640]         # (H, W) network input, multiples of 32; frames are letterboxed into it
batch_size: 16
eval_batch_size: null          # null: batch_size
num_workers: 2
persistent_workers: true
pin_memory: false
seed: 0                        # training order and augmentation streams
train_fraction: 1.0            # 0 < f <= 1: deterministic subset of the training images
subset_seed: 0
val_split: train               # train (held-out scenes) | test
val_frames: 100                # null: the whole split

augment:                       # training only; null: no augmentation. Each one off at its neutral value
  hsv_h: 0.015                 # hue shift, fraction of the hue circle: U(-h, h)
  hsv_s: 0.7                   # saturation x U(1 - s, 1 + s)
  hsv_v: 0.4                   # value x U(1 - v, 1 + v)
  flip: 0.5                    # horizontal flip probability
  scale: [0.75, 1.25]          # random zoom factor about the input centre
  translate: 0.1               # shift up to this fraction of the input width / height
  min_area_frac: 0.25          # keep a box only if this fraction of its area stays inside the input
  min_box_px: 2.0              # ... and both its sides are at least this long (input pixels)
  mosaic: 0.5                  # probability of a 2x2 mosaic of four frames (YOLOv4/v5) instead of one
