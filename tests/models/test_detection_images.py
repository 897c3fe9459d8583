"""Pictures of detections for TensorBoard."""

from __future__ import annotations

import numpy as np
import torch

from fsnet.callbacks.detection_images import CLASS_COLOURS, TRUE_COLOUR, draw_detections


def test_boxes_are_drawn_in_their_colours_and_low_scores_left_out():
    image = torch.zeros(3, 40, 60)
    picture = draw_detections(image, torch.tensor([[10.0, 5.0, 30.0, 25.0], [40.0, 20.0, 55.0, 35.0]]),
                              torch.tensor([2, 0]), torch.tensor([0.9, 0.1]),
                              true_boxes=torch.tensor([[2.0, 2.0, 8.0, 8.0]]), min_score=0.25)
    assert picture.shape == (40, 60, 3) and picture.dtype == np.uint8
    assert tuple(picture[15, 10]) == CLASS_COLOURS[2]          # left edge of the confident box
    assert tuple(picture[5, 2]) == TRUE_COLOUR                  # the true box
    assert not picture[22:34, 42:54].any()                      # the 0.1-score box is not drawn
