"""NocsPoseMAP against the plain per-pair transcription of the NOCS evaluation, and hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsnet.metrics.nocs_map import NocsPoseMAP, headline
from fsnet.metrics.nocs_reference import evaluate_reference
from random_results import random_nocs_results, split_result


def _evaluate(images, iou_mode="nocs_legacy"):
    metric = NocsPoseMAP(iou_mode=iou_mode)
    preds, targets = zip(*(split_result(im) for im in images), strict=True)
    metric.update(list(preds), list(targets))
    return metric.compute()


def _assert_same(result, reference, atol=1e-6):
    for key in ("iou_ap", "pose_ap"):
        ours, ref = result[key].numpy(), reference[key]
        assert ours.shape == ref.shape
        np.testing.assert_allclose(ours, ref, atol=atol, rtol=0, equal_nan=True, err_msg=key)


@pytest.mark.parametrize("seed", [0, 1])
def test_legacy_mode_reproduces_reference(seed):
    images = random_nocs_results(25, seed=seed, objects=(1, 7), rot_noise_deg=10, shift_noise_cm=3)
    result = _evaluate(images)
    _assert_same(result, evaluate_reference(images, "nocs_legacy"))
    # The comparison must not be vacuous: the curves vary between thresholds.
    assert 0 < np.nanmean(result["iou_ap"][-1].numpy()) < 1
    assert result["pose_ap"][-1, 10, 10] > result["pose_ap"][-1, 2, 2]


@pytest.mark.parametrize("mode", ["aabb", "exact"])
def test_correct_iou_modes_match_reference(mode):
    images = random_nocs_results(6, seed=3, objects=(2, 5))
    _assert_same(_evaluate(images, mode), evaluate_reference(images, mode))


def test_duplicate_detections_and_ties_follow_the_reference():
    images = random_nocs_results(10, seed=5, objects=(2, 4))
    for im in images:  # every prediction twice, same score: the second copy must be a false positive
        for key in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores"):
            im[key] = np.concatenate([im[key], im[key]])
    _assert_same(_evaluate(images), evaluate_reference(images))


def test_perfect_predictions():
    images = random_nocs_results(8, seed=2, miss_rate=0, false_positive_rate=0, rot_noise_deg=0,
                                 shift_noise_cm=0)
    for im in images:
        keep = im["gt_class_ids"]
        im.update(pred_class_ids=keep, pred_RTs=im["gt_RTs"], pred_scales=im["gt_scales"],
                  pred_scores=np.linspace(1, 0.5, len(keep)))
    result = _evaluate(images, "exact")
    present = np.unique(np.concatenate([im["gt_class_ids"] for im in images])) - 1
    iou_ap = result["iou_ap"].numpy()
    # IoU exactly 1 matches every threshold below 1 (the rule is IoU > threshold), none at 1.
    np.testing.assert_allclose(iou_ap[present, :100], 1.0, atol=1e-6)
    np.testing.assert_allclose(iou_ap[present, 100], 0.0)
    # The 0-degree / 0-cm column is numerical noise (acos near 1); every positive threshold matches.
    np.testing.assert_allclose(result["pose_ap"].numpy()[present][:, 1:, 1:], 1.0)


def test_hand_computed_ap():
    """One class, 2 ground truths, 3 predictions ranked TP, FP, TP: AP = 0.5 * 1 + 0.5 * 2/3."""
    rt = [np.eye(4) for _ in range(2)]
    rt[0][:3, 3] = [0, 0, 1]
    rt[1][:3, 3] = [0.5, 0, 1]
    far = np.eye(4)
    far[:3, 3] = [-2, 0, 3]
    size = np.array([0.1, 0.2, 0.1])
    laptop = 5
    preds = {"class_ids": [laptop] * 3, "RTs": np.stack([rt[0], far, rt[1]]), "scales": np.stack([size] * 3),
             "scores": [0.9, 0.8, 0.7]}
    targets = {"class_ids": [laptop] * 2, "RTs": np.stack(rt), "scales": np.stack([size] * 2)}
    metric = NocsPoseMAP(iou_mode="exact")
    metric.update([preds], [targets])
    table = headline(metric.compute())
    assert table["IoU50"]["laptop"] == pytest.approx(0.5 + 0.5 * 2 / 3, abs=1e-6)
    # Pose: the far prediction is dropped at the IoU gate, so it is no false positive there.
    assert table["5deg2cm"]["laptop"] == pytest.approx(1.0)
    # Classes with neither ground truth nor prediction: AP 0, as the NOCS script; mean includes them.
    assert table["IoU50"]["bottle"] == 0.0
    assert table["IoU50"]["mean"] == pytest.approx(table["IoU50"]["laptop"] / 6, abs=1e-6)


def test_class_without_ground_truth_but_with_predictions_is_nan():
    preds = {"class_ids": [1], "RTs": np.eye(4)[None], "scales": np.ones((1, 3)) * 0.1, "scores": [0.5]}
    targets = {"class_ids": np.zeros(0), "RTs": np.zeros((0, 4, 4)), "scales": np.zeros((0, 3))}
    metric = NocsPoseMAP()
    metric.update([preds], [targets])
    table = headline(metric.compute())
    assert np.isnan(table["IoU25"]["bottle"]) and np.isnan(table["IoU25"]["mean"])


def test_handle_visibility_changes_mug_rotation_rule():
    """A mug turned 90 degrees about y: wrong when its handle is visible, right when it is hidden."""
    turn = np.eye(4)
    turn[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    turn[:3, 3] = [0, 0, 1]
    base = np.eye(4)
    base[:3, 3] = [0, 0, 1]
    size = np.array([0.1, 0.1, 0.1])
    preds = {"class_ids": [6], "RTs": turn[None], "scales": size[None], "scores": [1.0]}
    results = {}
    for visible in (0, 1):
        targets = {"class_ids": [6], "RTs": base[None], "scales": size[None], "handle_visibility": [visible]}
        metric = NocsPoseMAP(iou_mode="exact")
        metric.update([preds], [targets])
        results[visible] = headline(metric.compute())["10deg10cm"]["mug"]
    assert results == {0: 1.0, 1: 0.0}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda p, t: p.pop("scores"), r"image 0 \(preds\): missing field\(s\) \['scores'\]"),
        (lambda p, t: p.update(RTs=np.eye(3)[None]), r"field 'RTs' has shape \(1, 3, 3\), expected \(N, 4, 4\)"),
        (lambda p, t: p.update(scales=np.full((1, 3), np.nan)), "field 'scales' holds NaN"),
        (lambda p, t: t.update(class_ids=[7]), "field 'class_ids' holds 7, outside 1..6"),
        (lambda p, t: p.update(scores=[0.5, 0.4]), "field 'scores' has 2 entries but 'class_ids' has 1"),
        (lambda p, t: p.update(scales=-np.ones((1, 3))), r"field 'scales' holds extents <= 0"),
        (lambda p, t: t.update(RTs=np.diag([1.0, 2.0, 1.0, 1.0])[None]), "not a scaled rotation sR"),
        (lambda p, t: t.update(handle_visibility=[-1]), "field 'handle_visibility' holds -1"),
    ],
)
def test_bad_input_is_rejected_with_the_field(change, message):
    preds = {"class_ids": [1], "RTs": np.eye(4)[None], "scales": np.ones((1, 3)), "scores": [0.5]}
    targets = {"class_ids": [1], "RTs": np.eye(4)[None], "scales": np.ones((1, 3))}
    change(preds, targets)
    with pytest.raises(ValueError, match=message):
        NocsPoseMAP().update([preds], [targets])


def test_similarity_transforms_in_both_conventions_pass_and_shears_do_not():
    from fsnet.metrics.nocs_map import rt_problem

    c, s = np.cos(0.7), np.sin(0.7)
    rt = np.eye(4)
    rt[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    scaled = rt.copy()
    scaled[:3, :3] *= 0.25  # [sR | T]
    assert rt_problem(np.stack([rt, scaled]).astype(np.float32).astype(np.float64)) is None
    sheared = scaled.copy()
    sheared[0, 1] += 0.01  # 4 % of s: a shear no rotation has
    assert "(entry 1)" in rt_problem(np.stack([rt, sheared]))


def test_unknown_iou_mode():
    with pytest.raises(ValueError, match="iou_mode must be one of"):
        NocsPoseMAP(iou_mode="box")


def test_reset_and_incremental_updates_agree():
    images = random_nocs_results(12, seed=9)
    whole = _evaluate(images)
    metric = NocsPoseMAP()
    for im in images:
        p, t = split_result(im)
        metric.update([p], [t])
    assert torch.equal(metric.compute()["pose_ap"].nan_to_num(-1), whole["pose_ap"].nan_to_num(-1))
    metric.reset()
    assert metric.pred_count == []
