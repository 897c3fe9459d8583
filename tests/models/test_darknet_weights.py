"""Darknet .weights files: the project's own weights written in the format and read back, and a file laid out
byte by byte as Darknet documents it (independent of the project's writer) read into the tiny YOLOv3."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import torch
from test_yolo import small_net

from fsnet.models.components.darknet_weights import load_darknet_weights, read_darknet_file, save_darknet_weights


def randomised(net):
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for conv, bn in net.darknet_layers():
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g) * 0.1)
            if bn is None:
                conv.bias.copy_(torch.randn(conv.bias.shape, generator=g))
            else:
                for t in (bn.weight, bn.bias, bn.running_mean):
                    t.copy_(torch.randn(t.shape, generator=g))
                bn.running_var.copy_(torch.rand(bn.running_var.shape, generator=g) + 0.5)
    return net.eval()


def test_round_trip_gives_identical_outputs(tmp_path):
    net = randomised(small_net())
    path = save_darknet_weights(net, tmp_path / "net.weights", seen=123456)
    header, values = read_darknet_file(path)
    assert header == {"major": 0, "minor": 2, "revision": 0, "seen": 123456}
    assert len(values) == sum(p.numel() for p in net.parameters()) + sum(
        bn.running_mean.numel() * 2 for _, bn in net.darknet_layers() if bn is not None)
    fresh = small_net().eval()
    report = load_darknet_weights(fresh, path)
    assert report.loaded == len(net.darknet_layers()) and report.skipped == [] and report.file_classes == 3
    x = torch.rand(1, 3, 64, 96)
    for a, b in zip(net(x), fresh(x), strict=True):
        assert torch.equal(a, b)


def test_layer_order_is_darknets(tmp_path):
    # The file is the layers' values one after the other in cfg order: the first values are the stem's
    # BatchNorm beta, the last ones the finest output convolution's kernel.
    net = randomised(small_net())
    _, values = read_darknet_file(save_darknet_weights(net, tmp_path / "net.weights"))
    stem_bn = net.stem[1]
    assert np.array_equal(values[:8], stem_bn.bias.detach().numpy())
    assert np.array_equal(values[8:16], stem_bn.weight.detach().numpy())
    last = net.outputs[-1].weight.detach().numpy().ravel()
    assert np.array_equal(values[-len(last):], last)


def test_other_class_count_skips_the_output_layers_and_prefix_files_load(tmp_path):
    coco = randomised(small_net(num_classes=80))
    path = save_darknet_weights(coco, tmp_path / "coco.weights")
    ours = small_net(num_classes=3)
    before = [o.weight.detach().clone() for o in ours.outputs]
    report = load_darknet_weights(ours, path)
    assert report.file_classes == 80
    outputs = [i for i, (_, bn) in enumerate(ours.darknet_layers()) if bn is None]
    assert report.skipped == outputs and report.loaded == len(ours.darknet_layers()) - len(outputs)
    assert all(torch.equal(a, o.weight) for a, o in zip(before, ours.outputs, strict=True))
    assert torch.equal(ours.stem[0].weight, coco.stem[0].weight)
    # A backbone-only file (like darknet53.conv.74): the first layers' values only.
    header = path.read_bytes()[:20]
    n_stem = ours.stem[0].weight.numel() + 4 * 8
    prefix = tmp_path / "prefix.weights"
    prefix.write_bytes(header + read_darknet_file(path)[1][:n_stem].tobytes())
    fresh = small_net(num_classes=3)
    assert load_darknet_weights(fresh, prefix).loaded == 1
    assert torch.equal(fresh.stem[0].weight, coco.stem[0].weight)


def test_foreign_files_are_refused(tmp_path):
    net = small_net()
    path = save_darknet_weights(randomised(small_net()), tmp_path / "net.weights")
    broken = tmp_path / "broken.weights"
    broken.write_bytes(path.read_bytes()[:-8])  # two values short: not a layer boundary
    with pytest.raises(ValueError, match="broken.weights: .* float values"):
        load_darknet_weights(net, broken)
    longer = tmp_path / "longer.weights"
    longer.write_bytes(path.read_bytes() + np.zeros(3, np.float32).tobytes())
    with pytest.raises(ValueError, match="longer.weights"):
        load_darknet_weights(net, longer)
    with pytest.raises(FileNotFoundError, match="missing"):
        load_darknet_weights(net, tmp_path / "nothing.weights")
    old = tmp_path / "old.weights"  # version 0.1: int32 'seen'
    old.write_bytes(np.array([0, 1, 0, 7], np.int32).tobytes() + read_darknet_file(path)[1].tobytes())
    assert read_darknet_file(old)[0]["seen"] == 7
    assert load_darknet_weights(net, old).loaded == len(net.darknet_layers())


# yolov3-tiny.cfg's convolutions in file order, written down from the cfg (not from the network):
# (in channels, filters, kernel, batch_normalize). Layers 15 and 22 of the cfg are the linear output
# convolutions (3 anchors * (5 + 80 COCO classes) = 255 filters, a bias, no BatchNorm); the route -1, 8
# before layer 21 concatenates the upsampled 128 channels with layer 8's 256.
TINY_CFG_CONVS = [(3, 16, 3, True), (16, 32, 3, True), (32, 64, 3, True), (64, 128, 3, True),
                  (128, 256, 3, True), (256, 512, 3, True), (512, 1024, 3, True), (1024, 256, 1, True),
                  (256, 512, 3, True), (512, 255, 1, False), (256, 128, 1, True), (384, 256, 3, True),
                  (256, 255, 1, False)]
PUBLISHED_TINY_BYTES = 35_434_956  # size of the published yolov3-tiny.weights (header version 0.2.0)


def tiny_yolo_modules(net):
    """The network's (conv, BatchNorm or None) in the cfg's order, named module by module."""
    backbone = [(net.stem[0], net.stem[1])] + [(stage[1][0], stage[1][1]) for stage in net.stages]
    coarse = [(net.neck_convs[0][0][0], net.neck_convs[0][0][1]), (net.head_convs[0][0][0], net.head_convs[0][0][1]),
              (net.outputs[0], None), (net.laterals[0][0], net.laterals[0][1])]
    fine = [(net.head_convs[1][0][0], net.head_convs[1][0][1]), (net.outputs[1], None)]
    return backbone + coarse + fine


@pytest.mark.parametrize(("version", "seen_format"), [((0, 2, 0), "<q"), ((0, 1, 0), "<i")])
def test_a_file_laid_out_as_darknet_documents_loads_into_the_tiny_yolo(tmp_path, version, seen_format):
    # Independent of save_darknet_weights: the header packed with struct, then every value its position in
    # the payload (float32 integers are exact below 2**24), so each tensor's expected values follow from the
    # documented order alone: per conv with BatchNorm beta, gamma, rolling mean, rolling variance, kernel;
    # without: bias, kernel.
    from hydra.utils import instantiate

    from fsnet.utils.config import compose_config

    cfg = compose_config("train", ["+experiment=detector_tiny", "model.net.num_classes=80"])
    net = instantiate(cfg.model.net)
    total = sum(o * i * k * k + (4 * o if bn else o) for i, o, k, bn in TINY_CFG_CONVS)
    path = tmp_path / "yolov3-tiny.weights"
    with path.open("wb") as f:
        f.write(struct.pack("<iii", *version) + struct.pack(seen_format, 32013312))
        np.arange(total, dtype="<f4").tofile(f)
    if version == (0, 2, 0):
        assert path.stat().st_size == PUBLISHED_TINY_BYTES
    report = load_darknet_weights(net, path)
    assert (report.loaded, report.skipped, report.file_classes, report.seen) == (13, [], 80, 32013312)

    offset = 0

    def expect(tensor, name):
        nonlocal offset
        values = torch.arange(offset, offset + tensor.numel(), dtype=torch.float32).view_as(tensor)
        assert torch.equal(tensor.detach(), values), f"layer {layer}: {name}"
        offset += tensor.numel()

    modules = tiny_yolo_modules(net)
    assert len(modules) == len(TINY_CFG_CONVS)
    for layer, ((conv, bn), (c_in, filters, k, has_bn)) in enumerate(zip(modules, TINY_CFG_CONVS, strict=True)):
        assert tuple(conv.weight.shape) == (filters, c_in, k, k) and (bn is not None) == has_bn, f"layer {layer}"
        if has_bn:
            for tensor, name in ((bn.bias, "beta"), (bn.weight, "gamma"), (bn.running_mean, "rolling mean"),
                                 (bn.running_var, "rolling variance")):
                expect(tensor, name)
        else:
            expect(conv.bias, "bias")
        expect(conv.weight, "kernel")
    assert offset == total
