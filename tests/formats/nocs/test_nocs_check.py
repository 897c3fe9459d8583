"""Agreement of mask, meta and label (fsnet.formats.nocs.check)."""

from __future__ import annotations

import numpy as np

from fsnet.formats.nocs import MetaEntry, consistency_problems
from nocs_tiny import make_frame


def test_consistency_bbox_against_mask_extent():
    arrays = make_frame("train", 0, np.random.default_rng(0))
    meta = [MetaEntry(*m) for m in arrays["meta"]]
    assert consistency_problems(arrays["mask"], meta, arrays["label"], bbox_tol=0) == []
    label = dict(arrays["label"], bboxes=arrays["label"]["bboxes"] + np.array([[0, 0, 0, 6], [0, 0, 0, 0]]))
    assert consistency_problems(arrays["mask"], meta, label, bbox_tol=5) == [
        ("label", "bboxes[0] = [5, 4, 20, 36] is 6 px from the mask extent [5, 4, 20, 30] of instance 1 "
                  "(tolerance 5 px)")]
    assert consistency_problems(arrays["mask"], meta, label, bbox_tol=6) == []
