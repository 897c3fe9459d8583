"""YOLOv3 network, box coding, loss and post-processing."""

from __future__ import annotations

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate

from fsnet.models.components.yolo import YOLOv3
from fsnet.models.components.yolo_boxes import cell_grid, decode_boxes, encode_boxes
from fsnet.models.components.yolo_loss import YoloLoss, shape_iou
from fsnet.models.components.yolo_postprocess import max_objectness_centres, postprocess
from fsnet.utils.config import compose_config


def net_config(name: str, *overrides: str):
    cfg = compose_config("train", [f"model=detector/{name}", *overrides])
    GlobalHydra.instance().clear()
    return cfg.model


@pytest.mark.parametrize("name, params, convs, strides", [("yolov3", 61_949_149, 75, [8, 16, 32]),
                                                          ("yolov3_tiny", 8_852_366, 13, [16, 32])])
def test_configs_build_darknets_published_networks(name, params, convs, strides):
    # With COCO's 80 classes the parameter counts are those of Darknet's yolov3.cfg / yolov3-tiny.cfg.
    net = instantiate(net_config(name, "model.net.num_classes=80").net)
    assert sum(p.numel() for p in net.parameters()) == params
    assert len(net.darknet_layers()) == convs and net.strides == strides
    outputs = [conv for conv, bn in net.darknet_layers() if bn is None]
    assert [c.out_channels for c in outputs] == [255] * len(strides)


def small_net(num_classes: int = 3) -> YOLOv3:
    anchors = [[[8, 8], [12, 20], [20, 12]], [[30, 30], [40, 60], [60, 40]]]
    return YOLOv3(num_classes, 8, [[16, 1, "conv"], [16, 0, "maxpool"], [32, 0, "maxpool"], [32, 0, "maxpool"]],
                  [2, 3], [{"convs": [[1, 16]], "head": [[3, 32]], "lateral": 8}, {"convs": [], "head": [[3, 16]]}],
                  anchors=anchors)


def test_forward_shapes_and_input_checks():
    net = small_net()
    out = net(torch.rand(2, 3, 64, 96))
    assert net.strides == [8, 16]
    assert [tuple(o.shape) for o in out] == [(2, 3, 8, 12, 8), (2, 3, 4, 6, 8)]
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.rand(1, 3, 60, 96))
    with pytest.raises(ValueError, match="taps"):
        YOLOv3(3, 8, [[16, 0, "maxpool"]], [0, 1], [{"head": [[3, 8]]}, {"head": [[3, 8]]}])
    with pytest.raises(ValueError, match="residual blocks need"):
        YOLOv3(3, 8, [[16, 2, "maxpool"]], [0], [{"head": [[3, 8]]}])
    with pytest.raises(ValueError, match="lateral"):
        YOLOv3(3, 8, [[16, 0, "maxpool"], [16, 0, "maxpool"]], [0, 1], [{"head": [[3, 8]]}, {"head": [[3, 8]]}])


def test_fused_network_gives_the_same_outputs():
    torch.manual_seed(0)
    net = small_net()
    with torch.no_grad():  # non-trivial BatchNorm statistics
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    x = torch.rand(2, 3, 64, 96)
    fused = net.fused_for_inference()
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    with torch.no_grad():
        for a, b in zip(net.eval()(x), fused(x), strict=True):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())  # the original is untouched


def test_stride1_maxpool_keeps_size_and_looks_right_and_down():
    from fsnet.models.components.yolo import MaxPoolStride1

    x = torch.arange(12.0).view(1, 1, 3, 4)
    y = MaxPoolStride1()(x)
    assert y.shape == x.shape
    assert y[0, 0, 0, 0] == x[0, 0, :2, :2].max() and y[0, 0, 2, 3] == x[0, 0, 2, 3]


def test_bias_prior_gives_the_expected_objectness():
    net = small_net()
    net.init_output_biases((64, 96), objects_per_image=4.0)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.Conv2d) and m.bias is None:
                m.weight.zero_()
            elif isinstance(m, torch.nn.Conv2d):
                m.weight.zero_()
    out = net.eval()(torch.rand(1, 3, 64, 96))
    # Zero weights leave the biases: every cell's objectness is p / (1 + p) with p = 4 / cells.
    for o in out:
        cells = o.shape[2] * o.shape[3]
        p = 4.0 / cells
        assert torch.allclose(torch.sigmoid(o[..., 4]), torch.tensor(p / (1 + p)))
        assert torch.allclose(torch.sigmoid(o[..., 5:]), torch.tensor(0.6 / 2.01 / (1 + 0.6 / 2.01)))


def test_decode_inverts_encode():
    g = torch.Generator().manual_seed(0)
    raw = torch.randn(2, 3, 4, 5, 8, generator=g)
    anchors = torch.tensor([[10.0, 14.0], [23.0, 27.0], [37.0, 58.0]])
    boxes = decode_boxes(raw, anchors, 16)
    # Centres lie in their cells.
    grid = cell_grid(4, 5)
    assert torch.all((boxes[..., :2] / 16 - grid >= 0) & (boxes[..., :2] / 16 - grid <= 1))
    cells = grid.expand(2, 3, 4, 5, 2).reshape(-1, 2)
    enc = encode_boxes(boxes.reshape(-1, 4), cells, anchors[None, :, None, None].expand(2, 3, 4, 5, 2).reshape(-1, 2),
                       16)
    assert torch.allclose(enc[:, :2], torch.sigmoid(raw[..., :2]).reshape(-1, 2), atol=1e-5)
    assert torch.allclose(enc[:, 2:], raw[..., 2:4].reshape(-1, 2), atol=1e-4)
    # Hand-computed: zero logits -> centre of the cell, anchor size.
    zero = decode_boxes(torch.zeros(1, 3, 1, 2, 8), anchors, 32)
    assert zero[0, 1, 0, 1].tolist() == pytest.approx([48.0, 16.0, 23.0, 27.0])


def test_assignment_rules():
    anchors = torch.tensor([[[10.0, 10.0], [20.0, 20.0], [40.0, 10.0]], [[80.0, 80.0], [160.0, 100.0], [300, 300]]])
    targets = torch.tensor([[0, 1, 40.0, 40.0, 60.0, 60.0],     # 20x20 centred (50, 50)
                            [1, 2, 0.0, 0.0, 150.0, 150.0]])    # 150x150 centred (75, 75)
    best = YoloLoss(assign="best").assign_targets(targets, anchors, [8, 32], [(16, 16), (8, 8)])
    assert [len(p["image"]) for p in best] == [1, 1]
    assert best[0]["anchor"].tolist() == [1] and best[0]["row"].tolist() == [6] and best[0]["col"].tolist() == [6]
    assert best[1]["anchor"].tolist() == [1] and best[1]["target"].tolist() == [1]  # 160x100 beats 80x80 (IoU)
    ratio = YoloLoss(assign="ratio", anchor_ratio=4.0).assign_targets(targets, anchors, [8, 32], [(16, 16), (8, 8)])
    # 20x20: anchors 10x10, 20x20, 40x10 (ratio 2, 1, 2) and 80x80 (ratio 4: not < 4).
    assert sorted(ratio[0]["anchor"].tolist()) == [0, 1, 2] and ratio[1]["target"].tolist().count(0) == 0
    assert shape_iou(torch.tensor([[20.0, 20.0]]), torch.tensor([[10.0, 10.0], [20.0, 20.0]])).tolist() == \
        [[0.25, 1.0]]


def test_loss_trains_a_tiny_net_on_one_image_and_gradients_flow():
    torch.manual_seed(0)
    net = small_net()
    net.init_output_biases((64, 96))
    images = torch.rand(2, 3, 64, 96)
    targets = torch.tensor([[0, 1, 10.0, 12.0, 30.0, 40.0], [1, 2, 40.0, 8.0, 90.0, 60.0]])
    loss = YoloLoss()
    terms = loss(net(images), targets, net.anchors, net.strides)
    terms["total"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    assert terms["positives"] > 0 and all(terms[k] > 0 for k in ("box", "obj", "cls"))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first = float(terms["total"].detach())
    for _ in range(60):
        opt.zero_grad()
        total = loss(net(images), targets, net.anchors, net.strides)["total"]
        total.backward()
        opt.step()
    assert float(total.detach()) < 0.3 * first
    empty = loss(net(images), torch.zeros(0, 6), net.anchors, net.strides)
    assert empty["box"] == 0 and empty["cls"] == 0 and empty["obj"] > 0
    mse = YoloLoss(box_loss="mse")(net(images), targets, net.anchors, net.strides)
    assert torch.isfinite(mse["total"])
    with pytest.raises(ValueError, match="targets"):
        loss(net(images), torch.zeros(3, 5), net.anchors, net.strides)


def test_postprocess_finds_a_planted_detection_and_its_centre():
    anchors = torch.tensor([[[16.0, 16.0]], [[64.0, 64.0]]])
    strides = [8, 16]
    fine, coarse = torch.full((1, 1, 8, 12, 7), -10.0), torch.full((1, 1, 4, 6, 7), -10.0)
    # One confident box of class 1 at fine cell (row 3, col 5): centre ((5.5) * 8, (3.5) * 8), size 16.
    fine[0, 0, 3, 5, :4] = 0.0
    fine[0, 0, 3, 5, 4] = 5.0
    fine[0, 0, 3, 5, 6] = 5.0
    # A weaker duplicate one cell right, same class: suppressed by NMS.
    fine[0, 0, 3, 6, :4] = torch.tensor([-2.0, 0.0, 0.0, 0.0])
    fine[0, 0, 3, 6, 4] = 3.0
    fine[0, 0, 3, 6, 6] = 3.0
    (det,) = postprocess([fine, coarse], anchors, strides, conf_threshold=0.1, iou_threshold=0.5)
    assert det["labels"].tolist() == [1]
    assert det["boxes"][0].tolist() == pytest.approx([36.0, 20.0, 52.0, 36.0], abs=1e-4)
    assert det["centres"][0].tolist() == pytest.approx([44.0, 28.0])
    obj = torch.zeros(4, 6)
    obj[2, 4] = 1.0
    obj[0, 0] = 2.0  # outside the box
    centres = max_objectness_centres(obj, torch.tensor([[40.0, 20.0, 96.0, 64.0], [0.0, 0.0, 4.0, 4.0]]), 16)
    assert centres.tolist() == [[72.0, 40.0], [8.0, 8.0]]  # the second box holds no cell centre: its own cell
