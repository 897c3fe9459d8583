"""DetectionMAP against pycocotools' COCOeval on random datasets, hand values, and its error paths."""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pytest
import torch
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from fsnet.constants import CATEGORIES
from fsnet.metrics.detection_map import DetectionMAP, format_table


def _random_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    xy = rng.uniform(0, 400, (n, 2))
    return np.concatenate([xy, xy + rng.uniform(8, 120, (n, 2))], axis=1)


def _jitter(rng: np.random.Generator, boxes: np.ndarray, scale: float) -> np.ndarray:
    wh = np.tile(boxes[:, 2:] - boxes[:, :2], 2)
    out = boxes + rng.normal(0, scale, boxes.shape) * wh
    out[:, 2:] = np.maximum(out[:, 2:], out[:, :2] + 1)
    return out


def _dataset(seed: int, ties: bool = False, absent_class: bool = False):
    """Images with 0-8 ground truths, detections = jittered gt + duplicates + false positives."""
    rng = np.random.default_rng(seed)
    n_img, n_cls = int(rng.integers(20, 51)), int(rng.integers(3, 7))
    preds, target = [], []
    for _ in range(n_img):
        n_gt = int(rng.integers(0, 9))
        gt = _random_boxes(rng, n_gt)
        gt_labels = rng.integers(1 if absent_class else 0, n_cls, n_gt)
        found = rng.random(n_gt) < 0.8
        dup = rng.random(n_gt) < 0.3
        n_fp = int(rng.integers(0, 5))
        boxes = np.concatenate([_jitter(rng, gt[found], 0.08), _jitter(rng, gt[dup], 0.15), _random_boxes(rng, n_fp)])
        labels = np.concatenate([gt_labels[found], gt_labels[dup], rng.integers(0, n_cls, n_fp)])
        wrong = rng.random(len(labels)) < 0.1
        labels[wrong] = rng.integers(0, n_cls, int(wrong.sum()))
        scores = rng.uniform(0, 1, len(labels))
        if ties:
            scores = np.round(scores * 5) / 5
        order = rng.permutation(len(labels))
        preds.append({"boxes": torch.tensor(boxes[order], dtype=torch.float32),
                      "scores": torch.tensor(scores[order], dtype=torch.float32),
                      "labels": torch.tensor(labels[order])})
        target.append({"boxes": torch.tensor(gt, dtype=torch.float32), "labels": torch.tensor(gt_labels)})
    return preds, target, n_cls


def _coco(preds, target, n_cls: int, max_det: int = 100, iou_thresholds=None) -> COCOeval:
    """COCOeval of the same data (xywh boxes, ids from 1), run silently."""
    def xywh(b: torch.Tensor) -> list[float]:
        x1, y1, x2, y2 = b.double().tolist()
        return [x1, y1, x2 - x1, y2 - y1]

    anns, dets = [], []
    for i, (p, t) in enumerate(zip(preds, target, strict=True)):
        for b, c in zip(t["boxes"], t["labels"].tolist(), strict=True):
            bb = xywh(b)
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": c + 1, "bbox": bb,
                         "area": bb[2] * bb[3], "iscrowd": 0})
        for b, s, c in zip(p["boxes"], p["scores"].tolist(), p["labels"].tolist(), strict=True):
            dets.append({"image_id": i + 1, "category_id": c + 1, "bbox": xywh(b), "score": s})
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = {"images": [{"id": i + 1} for i in range(len(target))], "annotations": anns,
                      "categories": [{"id": c + 1} for c in range(n_cls)]}
        gt.createIndex()
        ev = COCOeval(gt, gt.loadRes(dets), "bbox")
        ev.params.maxDets = [1, 10, max_det] if max_det > 10 else [1, max(1, max_det - 1), max_det]
        if iou_thresholds is not None:
            ev.params.iouThrs = np.asarray(iou_thresholds, dtype=np.float64)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev


def _coco_values(ev: COCOeval, n_cls: int) -> dict[str, np.ndarray]:
    prec = ev.eval["precision"][:, :, :, 0, -1]  # (T, R, K), last maxDets
    thr = ev.params.iouThrs

    def mean(x):
        return x[x > -1].mean() if (x > -1).any() else np.nan

    per_class = np.array([mean(prec[:, :, k]) for k in range(n_cls)])
    out = {"map": mean(prec), "map_per_class": per_class}
    for name, value in (("map_50", 0.5), ("map_75", 0.75)):
        hit = np.flatnonzero(np.isclose(thr, value))
        if len(hit):
            out[name] = mean(prec[hit[0]])
    hit = np.flatnonzero(np.isclose(thr, 0.5))
    if len(hit):
        out["map_50_per_class"] = np.array([mean(prec[hit[0], :, k]) for k in range(n_cls)])
    return out


def _assert_matches_coco(result: dict, ref: dict) -> None:
    for key, value in ref.items():
        np.testing.assert_allclose(result[key].double().numpy(), value, rtol=0, atol=1e-6, equal_nan=True,
                                   err_msg=key)


@pytest.mark.parametrize("seed,ties,absent", [(0, False, False), (1, True, False), (2, False, True),
                                              (3, True, True), (4, False, False), (5, True, False)])
def test_matches_pycocotools(seed, ties, absent):
    preds, target, n_cls = _dataset(seed, ties=ties, absent_class=absent)
    metric = DetectionMAP(num_classes=n_cls)
    metric.update(preds, target)
    result = metric.compute()
    ev = _coco(preds, target, n_cls)
    _assert_matches_coco(result, _coco_values(ev, n_cls))
    np.testing.assert_allclose([result["map"], result["map_50"], result["map_75"]], ev.stats[:3], atol=1e-6)
    present = torch.tensor([any((t["labels"] == c).any() for t in target) for c in range(n_cls)])
    assert torch.equal(result["classes_present"], present)
    assert torch.isnan(result["map_per_class"][~present]).all()
    assert 0.05 < float(result["map"]) < 0.95  # a non-trivial case


@pytest.mark.parametrize("seed", [6, 7])
def test_max_detections_matches_pycocotools(seed):
    preds, target, n_cls = _dataset(seed)
    metric = DetectionMAP(num_classes=n_cls, max_detections=3)
    metric.update(preds, target)
    result = metric.compute()
    _assert_matches_coco(result, _coco_values(_coco(preds, target, n_cls, max_det=3), n_cls))
    unlimited = DetectionMAP(num_classes=n_cls)
    unlimited.update(preds, target)
    assert not math.isclose(float(unlimited.compute()["map"]), float(result["map"]), abs_tol=1e-6)


def test_custom_iou_thresholds_match_pycocotools():
    preds, target, n_cls = _dataset(8)
    metric = DetectionMAP(num_classes=n_cls, iou_thresholds=[0.3, 0.6, 0.9])
    metric.update(preds, target)
    result = metric.compute()
    ref = _coco_values(_coco(preds, target, n_cls, iou_thresholds=[0.3, 0.6, 0.9]), n_cls)
    _assert_matches_coco(result, ref)
    # map_50 / map_75 are still evaluated, at their own thresholds
    default = _coco_values(_coco(preds, target, n_cls), n_cls)
    _assert_matches_coco(result, {k: default[k] for k in ("map_50", "map_75", "map_50_per_class")})


def test_hand_computed_ap():
    target = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0]]),
               "labels": torch.tensor([0, 0])}]
    preds = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 60.0, 60.0], [20.0, 20.0, 30.0, 30.0]]),
              "scores": torch.tensor([0.9, 0.8, 0.7]), "labels": torch.tensor([0, 0, 0])}]
    metric = DetectionMAP(num_classes=2)
    metric.update(preds, target)
    result = metric.compute()
    # recall 0.5 at precision 1 (51 recall points), then recall 1 at precision 2/3 (50 points)
    expected = (51 + 50 * 2 / 3) / 101
    for key in ("map", "map_50", "map_75"):
        assert float(result[key]) == pytest.approx(expected, abs=1e-6)
    assert torch.isnan(result["map_per_class"][1])
    assert result["classes_present"].tolist() == [True, False]


def test_greedy_matching_takes_highest_iou_and_needs_threshold():
    # The first detection overlaps both gts equally (IoU 2/3): COCO gives it the last one, gt 1. The second
    # detection then only has gt 0 left (IoU 0.45): a miss at 0.5, a hit at 0.3 (had the first detection
    # taken gt 0, the second would miss at 0.3 too, IoU 0.23 with gt 1).
    target = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [4.0, 0.0, 14.0, 10.0]]), "labels": torch.tensor([0, 0])}]
    det_a = [2.0, 0.0, 12.0, 10.0]
    det_b = [0.0, 0.0, 10.0, 4.5]  # IoU 0.45 with gt 0
    preds = [{"boxes": torch.tensor([det_a, det_b]), "scores": torch.tensor([0.9, 0.8]),
              "labels": torch.tensor([0, 0])}]
    strict = DetectionMAP(num_classes=1, iou_thresholds=[0.5])
    strict.update(preds, target)
    assert float(strict.compute()["map"]) == pytest.approx(51 / 101, abs=1e-6)  # recall 0.5 at precision 1
    loose = DetectionMAP(num_classes=1, iou_thresholds=[0.3])
    loose.update(preds, target)
    assert float(loose.compute()["map"]) == pytest.approx(1.0, abs=1e-6)
    _assert_matches_coco(loose.compute(), _coco_values(_coco(preds, target, 1, iou_thresholds=[0.3]), 1))


def test_iou_equal_to_threshold_matches():
    target = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [20.0, 0.0, 30.0, 10.0]]),
               "labels": torch.tensor([0, 0])}]
    preds = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [20.0, 0.0, 30.0, 5.0]]),  # IoU 1 and exactly 0.5
              "scores": torch.tensor([0.9, 0.8]), "labels": torch.tensor([0, 0])}]
    metric = DetectionMAP(num_classes=1, iou_thresholds=[0.5, 1.0])
    metric.update(preds, target)
    result = metric.compute()
    assert float(result["map_50"]) == pytest.approx(1.0, abs=1e-6)
    assert float(result["map"]) == pytest.approx((1 + 51 / 101) / 2, abs=1e-6)  # at 1.0 only the exact box
    _assert_matches_coco(result, _coco_values(_coco(preds, target, 1, iou_thresholds=[0.5, 1.0]), 1))


def test_perfect_and_empty_predictions():
    _, target, n_cls = _dataset(9)
    perfect = [{"boxes": t["boxes"], "scores": torch.rand(len(t["labels"])), "labels": t["labels"]} for t in target]
    metric = DetectionMAP(num_classes=n_cls)
    metric.update(perfect, target)
    result = metric.compute()
    assert float(result["map"]) == pytest.approx(1.0) and float(result["map_75"]) == pytest.approx(1.0)
    none = [{"boxes": torch.zeros(0, 4), "scores": torch.zeros(0), "labels": torch.zeros(0, dtype=torch.long)}
            for _ in target]
    metric = DetectionMAP(num_classes=n_cls)
    metric.update(none, target)
    result = metric.compute()
    assert float(result["map"]) == 0.0 and float(result["map_50"]) == 0.0
    present = result["classes_present"]
    assert (result["map_per_class"][present] == 0).all() and torch.isnan(result["map_per_class"][~present]).all()


def test_nothing_to_evaluate_is_nan():
    metric = DetectionMAP()
    metric.update([{"boxes": [], "scores": [], "labels": []}], [{"boxes": [], "labels": []}])
    result = metric.compute()
    assert math.isnan(float(result["map"])) and not result["classes_present"].any()


def test_two_updates_equal_one_and_reset():
    preds, target, n_cls = _dataset(10)
    one = DetectionMAP(num_classes=n_cls)
    one.update(preds, target)
    two = DetectionMAP(num_classes=n_cls)
    two.update(preds[:7], target[:7])
    two.update(preds[7:], target[7:])
    a, b = one.compute(), two.compute()
    for key in a:
        torch.testing.assert_close(a[key], b[key], equal_nan=True)
    two.reset()
    two.update(preds[:5], target[:5])
    small = DetectionMAP(num_classes=n_cls)
    small.update(preds[:5], target[:5])
    torch.testing.assert_close(two.compute()["map"], small.compute()["map"])
    assert not math.isclose(float(two.compute()["map"]), float(a["map"]), abs_tol=1e-6)


def test_detections_of_other_images_never_match():
    target = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0]]), "labels": torch.tensor([0])},
              {"boxes": torch.zeros(0, 4), "labels": torch.zeros(0, dtype=torch.long)}]
    preds = [{"boxes": torch.zeros(0, 4), "scores": torch.zeros(0), "labels": torch.zeros(0, dtype=torch.long)},
             {"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0]]), "scores": torch.tensor([1.0]),
              "labels": torch.tensor([0])}]
    metric = DetectionMAP(num_classes=1)
    metric.update(preds, target)
    assert float(metric.compute()["map"]) == 0.0


def test_format_table():
    metric = DetectionMAP()
    box = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    metric.update([{"boxes": box, "scores": torch.tensor([1.0]), "labels": torch.tensor([2])}],
                  [{"boxes": box, "labels": torch.tensor([2])}])
    table = format_table(metric.compute(), metric.class_names)
    lines = table.splitlines()
    assert lines[0].split() == ["class", "AP50", "AP50:95"]
    assert [line.split()[0] for line in lines[1:]] == [*CATEGORIES, "mean"]
    assert lines[3].split() == ["camera", "100.0", "100.0"] and lines[1].split() == ["bottle", "-", "-"]
    assert lines[-1].split() == ["mean", "100.0", "100.0"]
    with pytest.raises(ValueError, match="class_names has 2"):
        format_table(metric.compute(), ["a", "b"])


def test_default_class_names():
    assert DetectionMAP().class_names == CATEGORIES
    assert DetectionMAP(num_classes=3).class_names == ("0", "1", "2")


def test_errors():
    ok_p = {"boxes": torch.zeros(1, 4), "scores": torch.ones(1), "labels": torch.zeros(1, dtype=torch.long)}
    ok_t = {"boxes": torch.zeros(1, 4), "labels": torch.zeros(1, dtype=torch.long)}
    metric = DetectionMAP(num_classes=3)
    with pytest.raises(ValueError, match="2 prediction dicts but 1 target"):
        metric.update([ok_p, ok_p], [ok_t])
    with pytest.raises(ValueError, match=r"image 1 \(preds\): missing key 'scores'"):
        metric.update([ok_p, {"boxes": torch.zeros(1, 4), "labels": torch.zeros(1)}], [ok_t, ok_t])
    with pytest.raises(ValueError, match=r"image 0 \(preds\): 'boxes' must have shape \(N, 4\)"):
        metric.update([{**ok_p, "boxes": torch.zeros(1, 5)}], [ok_t])
    with pytest.raises(ValueError, match=r"image 0 \(target\): 'labels' must have shape \(1,\)"):
        metric.update([ok_p], [{**ok_t, "labels": torch.zeros(2, dtype=torch.long)}])
    with pytest.raises(ValueError, match=r"image 0 \(preds\): label 3 outside 0..2"):
        metric.update([{**ok_p, "labels": torch.tensor([3])}], [ok_t])
    with pytest.raises(ValueError, match=r"image 0 \(target\): label -1 outside"):
        metric.update([ok_p], [{**ok_t, "labels": torch.tensor([-1])}])
    with pytest.raises(ValueError, match="non-integer"):
        metric.update([{**ok_p, "labels": torch.tensor([0.5])}], [ok_t])
    with pytest.raises(ValueError, match="x2 < x1"):
        metric.update([ok_p], [{**ok_t, "boxes": torch.tensor([[5.0, 0.0, 1.0, 1.0]])}])
    with pytest.raises(ValueError, match="'scores' holds NaN"):
        metric.update([{**ok_p, "scores": torch.tensor([float("nan")])}], [ok_t])
    with pytest.raises(ValueError, match="expected a dict"):
        metric.update([ok_p], [[1, 2]])
    assert metric.compute()["classes_present"].sum() == 0  # nothing was stored by the failed updates
    with pytest.raises(ValueError, match="num_classes must be a positive integer"):
        DetectionMAP(num_classes=0)
    with pytest.raises(ValueError, match="max_detections must be a positive integer"):
        DetectionMAP(max_detections=0)
    with pytest.raises(ValueError, match=r"iou_thresholds must be .* in \[0, 1\]"):
        DetectionMAP(iou_thresholds=[0.5, 1.5])
    with pytest.raises(ValueError, match="class_names has 2 names"):
        DetectionMAP(num_classes=3, class_names=["a", "b"])
