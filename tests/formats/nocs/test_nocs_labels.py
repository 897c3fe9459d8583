"""Checks of label dicts on their own (fsnet.formats.nocs.labels)."""

from __future__ import annotations

import numpy as np

from fsnet.formats.nocs import label_problems
from nocs_tiny import H, W, make_frame


def test_label_problems_shapes_and_values():
    label = make_frame("test", 0, np.random.default_rng(0))["label"]
    assert label_problems(label, (H, W)) == []
    assert label_problems(dict(label, bboxes=label["bboxes"][:, :3])) == [
        "'bboxes' has shape (2, 3), expected (2, 4) (N = 2 instances)"]
    out = label_problems(dict(label, bboxes=np.array([[0, 0, 10, 10], [5, 5, 60, 10]])), (H, W))
    assert out == ["bboxes[1] = [5, 5, 60, 10] [y1, x1, y2, x2] lies outside the 64x48 image"]
    assert label_problems(dict(label, scales=np.array([0.1, np.inf], np.float32))) == [
        "'scales' has non-finite values"]
    reflected = label["rotations"].copy()
    reflected[1, :, 0] *= -1
    out = label_problems(dict(label, rotations=reflected))
    assert len(out) == 2 and out[0].startswith("rotations[1] is not a rotation") and "det = -1" in out[0]
    assert out[1].startswith("poses[1] differs")
    assert label_problems([1, 2]) == ["expected a dict of label arrays, got list"]
