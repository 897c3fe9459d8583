"""Tests of fsnet.geometry.boxes2d against hand values, naive loops and a brute-force greedy NMS."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsnet.geometry.boxes2d import (
    batched_nms,
    box_area,
    box_iou,
    cxcywh_to_xyxy,
    generalized_box_iou_pairwise,
    nms,
    xyxy_to_cxcywh,
)

F64 = torch.float64


def _random_boxes(n: int, rng: np.random.Generator, size: float = 100.0) -> torch.Tensor:
    xy = rng.uniform(0, size, (n, 2))
    wh = rng.uniform(1, size / 2, (n, 2))
    return torch.as_tensor(np.concatenate([xy, xy + wh], axis=1), dtype=F64)


def _naive_iou(a, b) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _greedy_nms(boxes, scores, threshold, classes=None) -> list[int]:
    """Textbook greedy NMS in plain python (stable on equal scores)."""
    boxes, scores = boxes.tolist(), scores.tolist()
    classes = [0] * len(boxes) if classes is None else classes.tolist()
    order = sorted(range(len(boxes)), key=lambda i: -scores[i])  # python's sort is stable
    kept: list[int] = []
    for i in order:
        if all(classes[k] != classes[i] or _naive_iou(boxes[k], boxes[i]) <= threshold for k in kept):
            kept.append(i)
    return kept


def _nms_case(seed: int):
    """Random boxes with exact duplicates, near duplicates and tied scores."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 40))
    boxes = _random_boxes(n, rng)
    n_dup = int(rng.integers(0, n + 1))
    src = rng.integers(0, n, n_dup)
    dup = boxes[src] + torch.as_tensor(rng.choice([0.0, 1.0], (n_dup, 1)) * rng.normal(0, 2, (n_dup, 4)))
    boxes = torch.cat([boxes, dup])
    scores = torch.as_tensor(rng.integers(0, 6, len(boxes)) / 5.0, dtype=F64)  # many ties
    if seed % 2:
        scores = torch.as_tensor(rng.uniform(0, 1, len(boxes)), dtype=F64)
    classes = torch.as_tensor(rng.integers(0, 3, len(boxes)))
    return boxes, scores, classes


def test_conversions_round_trip_and_values():
    rng = np.random.default_rng(0)
    boxes = _random_boxes(50, rng).reshape(5, 10, 4)
    torch.testing.assert_close(cxcywh_to_xyxy(xyxy_to_cxcywh(boxes)), boxes)
    cxcywh = xyxy_to_cxcywh(torch.tensor([[1.0, 2.0, 5.0, 10.0]]))
    torch.testing.assert_close(cxcywh, torch.tensor([[3.0, 6.0, 4.0, 8.0]]))
    torch.testing.assert_close(cxcywh_to_xyxy(cxcywh), torch.tensor([[1.0, 2.0, 5.0, 10.0]]))


def test_box_area_coco_convention_and_clamp():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 5.0], [2.0, 2.0, 1.0, 4.0], [0.0, 0.0, 0.0, 3.0]])
    torch.testing.assert_close(box_area(boxes), torch.tensor([50.0, 0.0, 0.0]))
    assert box_area(torch.zeros(2, 3, 4)).shape == (2, 3)


def test_box_iou_hand_values():
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    b = torch.tensor([[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0], [5.0, 0.0, 15.0, 10.0],
                      [0.0, 0.0, 10.0, 5.0], [10.0, 0.0, 20.0, 10.0]])
    torch.testing.assert_close(box_iou(a, b), torch.tensor([[1.0, 0.0, 1 / 3, 0.5, 0.0]]))
    empty = torch.tensor([[3.0, 3.0, 3.0, 3.0]])
    assert box_iou(empty, empty).item() == 0.0  # union 0 -> 0, not NaN
    assert box_iou(torch.zeros(0, 4), b).shape == (0, 5)


def test_box_iou_matches_naive_double_loop():
    rng = np.random.default_rng(1)
    a, b = _random_boxes(17, rng), _random_boxes(9, rng)
    naive = torch.tensor([[_naive_iou(x, y) for y in b.tolist()] for x in a.tolist()], dtype=F64)
    torch.testing.assert_close(box_iou(a, b), naive, rtol=0, atol=1e-12)
    torch.testing.assert_close(box_iou(a.float(), b.float()), naive.float(), rtol=0, atol=1e-6)


def test_giou_hand_values():
    box = torch.tensor([0.0, 0.0, 10.0, 10.0], dtype=F64)
    inner = torch.tensor([2.0, 3.0, 6.0, 8.0], dtype=F64)
    assert generalized_box_iou_pairwise(box, box).item() == pytest.approx(1.0, abs=1e-6)
    # nested boxes: the enclosing box is the union, GIoU = IoU = 20 / 100
    assert generalized_box_iou_pairwise(box, inner).item() == pytest.approx(0.2, abs=1e-6)
    far = torch.tensor([90.0, 90.0, 100.0, 100.0], dtype=F64)
    # disjoint: IoU 0, enclosing 100 x 100, union 200 -> -(10000 - 200) / 10000
    assert generalized_box_iou_pairwise(box, far).item() == pytest.approx(-0.98, abs=1e-6)
    assert generalized_box_iou_pairwise(box, far).item() < 0


def test_giou_broadcasts_and_matches_iou_for_nested():
    rng = np.random.default_rng(2)
    outer = _random_boxes(20, rng)
    inner = outer.clone()
    inner[:, :2] += 0.25 * (outer[:, 2:] - outer[:, :2])
    inner[:, 2:] -= 0.25 * (outer[:, 2:] - outer[:, :2])
    iou = box_iou(outer, inner).diagonal()
    torch.testing.assert_close(generalized_box_iou_pairwise(outer, inner), iou, rtol=0, atol=1e-6)
    out = generalized_box_iou_pairwise(outer[:, None, :], inner[None, :3, :])
    assert out.shape == (20, 3)


def test_giou_gradcheck_float64():
    rng = np.random.default_rng(3)
    a = _random_boxes(6, rng).requires_grad_(True)
    b = _random_boxes(6, rng).requires_grad_(True)
    assert torch.autograd.gradcheck(generalized_box_iou_pairwise, (a, b), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("threshold", [0.3, 0.5, 0.7])
def test_nms_matches_brute_force_greedy(threshold):
    for seed in range(60):
        boxes, scores, _ = _nms_case(seed)
        kept = nms(boxes, scores, threshold)
        assert kept.dtype == torch.int64
        assert kept.tolist() == _greedy_nms(boxes, scores, threshold), f"seed {seed}"


@pytest.mark.parametrize("threshold", [0.3, 0.5, 0.7])
def test_batched_nms_matches_per_class_brute_force(threshold):
    for seed in range(60):
        boxes, scores, classes = _nms_case(seed)
        kept = batched_nms(boxes, scores, classes, threshold)
        assert kept.dtype == torch.int64
        assert kept.tolist() == _greedy_nms(boxes, scores, threshold, classes), f"seed {seed}"


def test_nms_float32_and_chain_needing_many_rounds():
    # A chain where each box overlaps the next one by IoU 0.6: greedy keeps every other box, Fast-NMS would
    # keep only the first one; the fixed point must get the greedy answer.
    x = torch.arange(12, dtype=torch.float32) * 2.5
    boxes = torch.stack([x, torch.zeros_like(x), x + 10, torch.full_like(x, 10)], dim=1)
    scores = torch.linspace(1, 0.1, 12)
    assert box_iou(boxes[:1], boxes[1:2]).item() == pytest.approx(0.6)
    expected = _greedy_nms(boxes.double(), scores.double(), 0.5)
    assert nms(boxes, scores, 0.5).tolist() == expected
    assert len(expected) > 1 and expected == sorted(expected)


def test_nms_duplicates_and_ties():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0]] * 3 + [[50.0, 50.0, 60.0, 60.0]])
    scores = torch.tensor([0.5, 0.9, 0.9, 0.1])
    assert nms(boxes, scores, 0.5).tolist() == [1, 3]  # first of the tied 0.9 wins
    assert batched_nms(boxes, scores, torch.tensor([0, 1, 1, 0]), 0.5).tolist() == [1, 0, 3]
    # IoU exactly at the threshold is not suppressed (strictly greater suppresses)
    half = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 5.0]])
    assert nms(half, torch.tensor([1.0, 0.5]), 0.5).tolist() == [0, 1]


def test_nms_empty_input():
    for out in (nms(torch.zeros(0, 4), torch.zeros(0), 0.5),
                batched_nms(torch.zeros(0, 4), torch.zeros(0), torch.zeros(0, dtype=torch.long), 0.5)):
        assert out.dtype == torch.int64 and out.shape == (0,)


def test_batched_nms_offsets_do_not_matter_for_negative_or_large_coordinates():
    boxes = torch.tensor([[-100.0, -100.0, -90.0, -90.0], [-100.0, -100.0, -90.0, -90.0],
                          [1e6, 1e6, 1e6 + 10, 1e6 + 10], [1e6, 1e6, 1e6 + 10, 1e6 + 9]])
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6])
    assert batched_nms(boxes, scores, torch.tensor([0, 1, 0, 0]), 0.5).tolist() == [0, 1, 2]


def test_errors():
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 4\)"):
        xyxy_to_cxcywh(torch.zeros(3, 5))
    with pytest.raises(ValueError, match=r"a: expected shape \(N, 4\)"):
        box_iou(torch.zeros(2, 3, 4), torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"scores: expected shape \(3,\)"):
        nms(torch.zeros(3, 4), torch.zeros(4), 0.5)
    with pytest.raises(ValueError, match=r"classes: expected shape \(3,\)"):
        batched_nms(torch.zeros(3, 4), torch.zeros(3), torch.zeros(2), 0.5)
    with pytest.raises(ValueError, match="torch.Tensor"):
        box_area([[0, 0, 1, 1]])
