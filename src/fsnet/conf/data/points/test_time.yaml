# How test time turns an object box into points (fsnet.data.components.points.PointConfig fields): what the
# data configs compose into `data.test_points` (`- points@test_points: test_time` in their defaults, which add
# n_points, cut and sphere_factor from `data.train_points`), and the DataModules' `test_points` defaults when
# they are built from Python (fsnet.data.components.points.default_test_points). Validation uses these too,
# with the training min_object_points. Training's own settings: `data.train_points`.
slab_radius_mm: {default: 400}   # the reference code's test slab, wider than training's 300 mm
min_cut_points: 50
widen_factor: 1.5
max_widen: 3                     # widen the cut (x1.5 each) while fewer than min_cut_points remain
centre: [detection, box_centre, box_median]   # mask_median is an oracle (ground-truth mask)
centre_window: 2
min_object_points: 0             # a detector cannot know the mask: never drop for lack of object points
jitter_scale: null               # the box is the detector's (or the ground truth's), as it is: no jitter
jitter_shift: 0.0
