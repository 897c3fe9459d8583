"""The detector -> pose-network hand-over: detector output in pixels becomes Detection records."""

from __future__ import annotations

import pytest
import torch

from fsnet.formats.detections import Detection, detections_from_prediction


def test_boxes_round_outwards_classes_shift_and_centres_become_pixels():
    boxes = torch.tensor([[10.2, 20.7, 30.5, 40.0], [-5.0, -3.0, 700.0, 500.0], [630.0, 100.0, 660.0, 120.0]])
    dets = detections_from_prediction("test/scene_1/0000", boxes, torch.tensor([0.9, 0.5, 0.2]),
                                      torch.tensor([0, 5, 2]), torch.tensor([[15.9, 25.1], [-1.0, 480.0],
                                                                              [639.5, 110.0]]), (480, 640))
    assert dets[0] == Detection("test/scene_1/0000", (20, 10, 40, 31), 1, float(torch.tensor(0.9)), (25, 15))
    assert dets[1].box == (0, 0, 480, 640) and dets[1].class_id == 6 and dets[1].centre == (479, 0)
    assert dets[2].box == (100, 630, 120, 640) and dets[2].centre == (110, 639)
    # Without centres the pose pipeline falls back to its next centre source.
    assert detections_from_prediction("f", boxes[:1], [0.5], [1], None, (480, 640))[0].centre is None


def test_boxes_outside_the_image_are_dropped_and_mismatched_rows_refused():
    dets = detections_from_prediction("f", [[700.0, 10.0, 720.0, 20.0], [1.0, 1.0, 2.0, 2.0]], [0.3, 0.4], [0, 0],
                                      None, (480, 640))
    assert [d.box for d in dets] == [(1, 1, 2, 2)]
    with pytest.raises(ValueError, match="one row per detection"):
        detections_from_prediction("f", [[0.0, 0.0, 1.0, 1.0]], [0.3, 0.4], [0], None, (480, 640))
