"""PoseEstimator on frames of the tiny synthetic dataset: given boxes, the detector, one batch per frame, units,
input errors, and the same samples and poses as the test DataModule (predict_step)."""

from __future__ import annotations

import json

import lightning as L
import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from fsnet.cli.train import datamodule_config
from fsnet.constants import CATEGORIES
from fsnet.data.components.nocs_objects import NocsObjectDataset
from fsnet.geometry.camera import Camera
from fsnet.inference import STAGES, PoseEstimator
from fsnet.inference.checkpoint import build_module, load_checkpoint
from tiny_runs import detector_config, pose_config


@pytest.fixture(scope="module")
def estimator(pose_ckpt):
    return PoseEstimator.from_checkpoints(pose_ckpt)


@pytest.fixture(scope="module")
def test_set(estimator, tiny_root):
    return NocsObjectDataset(tiny_root, "test", points=estimator.points, seed=estimator.seed)


def frame_inputs(test_set, f=0):
    frame = test_set.frames[f]
    gt = test_set.frame_targets(f)
    boxes = [(CATEGORIES[c - 1] if i % 2 else int(c), (x1, y1, x2, y2), 0.9)
             for i, (c, (y1, x1, y2, x2)) in enumerate(zip(gt["class_ids"], test_set.frame_boxes(f), strict=True))]
    return frame.load_color(), frame.load_depth(), Camera.from_matrix(test_set.K), boxes


def count_forwards(monkeypatch, net):
    calls = []
    forward = net.forward

    def spy(points, *args, **kwargs):
        calls.append(points.shape[0])
        return forward(points, *args, **kwargs)

    monkeypatch.setattr(net, "forward", spy)
    return calls


def test_given_boxes_go_through_the_network_as_one_batch(estimator, test_set, monkeypatch):
    color, depth, camera, boxes = frame_inputs(test_set)
    assert len(boxes) >= 2
    calls = count_forwards(monkeypatch, estimator.pose_model.net)
    frame = estimator.estimate(color, depth, camera, boxes=boxes)
    assert calls == [len(boxes)] and len(frame.objects) == len(boxes) and frame.dropped == 0
    assert frame.image_size == depth.shape and set(frame.timings) == {*STAGES, "total"}
    assert frame.timings["detect"] == 0.0 and frame.timings["network"] > 0
    assert frame.timings["total"] >= sum(frame.timings[s] for s in STAGES) * 0.999
    gt = test_set.frame_targets(0)
    for obj, class_id, box in zip(frame.objects, gt["class_ids"], test_set.frame_boxes(0), strict=True):
        assert obj.class_id == class_id and obj.category == CATEGORIES[class_id - 1] and obj.score == pytest.approx(0.9)
        assert obj.box == (box[1], box[0], box[3], box[2])  # xyxy of the label's [y1, x1, y2, x2]
        np.testing.assert_allclose(obj.R @ obj.R.T, np.eye(3), atol=1e-5)
        assert np.linalg.det(obj.R) == pytest.approx(1.0, abs=1e-5)
        assert 0.1 < obj.t[2] < 5.0 and (obj.size > 0).all() and (obj.size < 2.0).all()  # metres
        np.testing.assert_array_equal(obj.pose[:3, :3], obj.R)
        np.testing.assert_array_equal(obj.pose[:3, 3], obj.t)
    document = json.loads(json.dumps(frame.to_json()))
    assert len(document["objects"]) == len(boxes) and len(document["objects"][0]["pose"]) == 4


def test_bfloat16_networks_give_nearly_the_float32_poses(pose_ckpt, detector_ckpt, test_set, monkeypatch):
    """The networks under bfloat16 autocast (the native kernels widen their inputs): the same objects, poses a
    little off (proof that the reduced format ran), and the detector's boxes decoded in float32."""
    color, depth, camera, boxes = frame_inputs(test_set)
    exact = PoseEstimator.from_checkpoints(pose_ckpt).estimate(color, depth, camera, boxes=boxes)
    fast = PoseEstimator.from_checkpoints(pose_ckpt, detector_ckpt, precision="bfloat16")
    frame = fast.estimate(color, depth, camera, boxes=boxes)
    assert len(frame.objects) == len(exact.objects) == len(boxes)
    shift = max(float(np.abs(a.t - b.t).max()) for a, b in zip(frame.objects, exact.objects, strict=True))
    assert 0 < shift < 0.01  # metres
    decoded = []
    predict = fast.detector.predict_frames
    monkeypatch.setattr(fast.detector, "predict_frames", lambda batch, outputs, **k: decoded.extend(
        o.dtype for o in outputs) or predict(batch, outputs, **k))
    fast.detect(color)
    assert decoded and set(decoded) == {torch.float32}
    with pytest.raises(ValueError, match=r"precision: expected one of \['float32', 'bfloat16'\]"):
        PoseEstimator.from_checkpoints(pose_ckpt, precision="float16")


def test_float_depth_in_metres_gives_the_same_poses(estimator, test_set):
    color, depth, camera, boxes = frame_inputs(test_set)
    mm = estimator.estimate(color, depth, camera, boxes=boxes)
    metres = estimator.estimate(color, depth.astype(np.float32) / 1000.0, camera.matrix(), boxes=boxes)
    scaled = estimator.estimate(color, depth.astype(np.float32), camera, boxes=boxes, depth_scale=0.001)
    for a, b, c in zip(mm.objects, metres.objects, scaled.objects, strict=True):
        np.testing.assert_allclose(a.t, b.t, atol=1e-4)
        np.testing.assert_allclose(a.t, c.t, atol=1e-4)
        np.testing.assert_allclose(a.size, b.size, atol=1e-4)


def test_no_boxes_means_no_objects_and_no_network_call(estimator, test_set, monkeypatch):
    color, depth, camera, _ = frame_inputs(test_set)
    calls = count_forwards(monkeypatch, estimator.pose_model.net)
    frame = estimator.estimate(color, depth, camera, boxes=[])
    assert frame.objects == [] and calls == [] and frame.timings["network"] == 0.0


def test_bad_inputs_give_clear_errors(estimator, test_set):
    color, depth, camera, boxes = frame_inputs(test_set)
    with pytest.raises(ValueError, match=r"colour image is 160x120 but the depth image 80x120"):
        estimator.estimate(color, depth[:, :80], camera, boxes=boxes)
    with pytest.raises(ValueError, match="depth image: expected uint16 millimetres or float32 metres, got uint8"):
        estimator.estimate(color, depth.astype(np.uint8), camera, boxes=boxes)
    with pytest.raises(ValueError, match=r"colour image: expected \(H, W, 3\) uint8"):
        estimator.estimate(color[..., 0], depth, camera, boxes=boxes)
    with pytest.raises(ValueError, match="camera: no intrinsics given and the pose checkpoint records none"):
        estimator.estimate(color, depth, boxes=boxes)
    with pytest.raises(ValueError, match=r"boxes\[1\]"):
        estimator.estimate(color, depth, camera, boxes=[boxes[0], ("teapot", (0, 0, 5, 5), 1.0)])
    with pytest.raises(ValueError, match="no detector"):
        estimator.estimate(color, depth, camera)


def test_the_estimator_reproduces_the_test_datamodules_samples_and_poses(pose_ckpt, estimator, test_set, tiny_root,
                                                                         tmp_path):
    cfg = pose_config(tiny_root, tmp_path)
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    module = build_module(load_checkpoint(pose_ckpt, "pose"))
    predicted = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False).predict(module, datamodule)
    by_frame: dict[int, list] = {}
    for batch in predicted:
        for i, f in enumerate(batch["frame_index"].tolist()):
            by_frame.setdefault(f, []).append({k: batch[k][i] for k in ("class_id", "score", "box", "R", "T", "size")})
    datamodule.setup("test")
    assert len(by_frame) == len(test_set.frames) == len(datamodule.test_set.frames)
    for f in range(len(test_set.frames)):
        depth, mask = test_set.frame_images(f)
        queries = [test_set.object_query(int(i)) for i in test_set.items_of_frame(f)]
        poses = estimator.estimate_objects(depth, test_set.K, queries, frame_index=f, mask=mask)
        assert len(poses.objects) == len(by_frame[f])
        for obj, ref in zip(poses.objects, by_frame[f], strict=True):
            assert obj.class_id == int(ref["class_id"]) and obj.score == pytest.approx(float(ref["score"]))
            y1, x1, y2, x2 = ref["box"].tolist()
            assert obj.box == (x1, y1, x2, y2)
            # The fused copy (BatchNorm folded) against the plain module: float rounding only.
            np.testing.assert_allclose(obj.R, ref["R"].double().numpy(), atol=1e-4)
            np.testing.assert_allclose(obj.t, ref["T"].double().numpy(), atol=1e-5)
            np.testing.assert_allclose(obj.size, ref["size"].double().numpy(), atol=1e-5)


def test_the_detector_finds_the_objects_as_its_predict_step_does(pose_ckpt, detector_ckpt, test_set, tiny_root,
                                                                 tmp_path, monkeypatch):
    estimator = PoseEstimator.from_checkpoints(pose_ckpt, detector_ckpt, fuse=False)  # exact: the plain networks
    color, depth, camera, _ = frame_inputs(test_set)
    calls = count_forwards(monkeypatch, estimator.pose_model.net)
    frame = estimator.estimate(color, depth, camera)
    assert frame.timings["detect"] > 0 and len(frame.objects) + frame.dropped <= 5  # model.max_detections
    assert len(calls) == (1 if frame.objects else 0)
    cfg = detector_config(tiny_root, tmp_path)
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    module = build_module(load_checkpoint(detector_ckpt, "detector"))
    predicted = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False).predict(module, datamodule)
    first = [d for d in predicted[0] if d["frame"] == test_set.frames[0].name]
    queries = estimator.detect(color)
    assert [(q.box, q.class_id, q.centre) for q in queries] == [(tuple(d["box"]), d["class_id"], tuple(d["centre"]))
                                                                 for d in first]
    assert [q.score for q in queries] == pytest.approx([d["score"] for d in first], rel=1e-5)  # batch of 2 vs 1


def test_thresholding_before_nms_at_the_hand_over_score_keeps_the_same_detections(detector_ckpt, tiny_root,
                                                                                   tmp_path):
    cfg = detector_config(tiny_root, tmp_path, "model.max_detections=100")
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    datamodule.setup("test")
    batch = next(iter(datamodule.test_dataloader()))
    module = build_module(load_checkpoint(detector_ckpt, "detector"))
    with torch.inference_mode():
        full = module.predict_frames(batch)
        for image in full:
            scores = image["scores"]
            assert len(scores) > 4
        threshold = float(torch.cat([p["scores"] for p in full]).median())
        fast = module.predict_frames(batch, min_score=threshold)
    for a, b in zip(full, fast, strict=True):
        keep = a["scores"] >= threshold
        assert 0 < int(keep.sum()) < len(keep)  # the threshold cuts both ways
        for key in ("boxes", "scores", "labels", "centres"):
            assert torch.equal(a[key][keep], b[key]), key
