"""The picture callback draws its own number of objects of the batch the module keeps."""

from __future__ import annotations

import torch

from fsnet.callbacks.pose_images import PoseImageLogger, first_objects


def test_the_callback_cuts_the_kept_batch_to_its_number_of_objects():
    vis = {"frame_index": torch.arange(10), "gt": {"R": torch.eye(3).expand(10, 3, 3)}, "class_names": ("a", "b")}
    cut = first_objects(vis, 3)
    assert cut["frame_index"].tolist() == [0, 1, 2] and cut["gt"]["R"].shape == (3, 3, 3)
    assert cut["class_names"] == ("a", "b") and vis["frame_index"].shape == (10,)  # the module's copy intact
    assert PoseImageLogger(num_objects=0).num_objects == 1
