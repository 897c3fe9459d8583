"""YOLOv3 (Darknet-53 backbone, three scales) and YOLOv3-tiny as configurations of one network.

The architecture is data, not code: a backbone of stages and a list of heads, coarsest first, as Darknet's
``yolov3.cfg`` and ``yolov3-tiny.cfg`` lay them out (``conf/model/detector/``). The module order of the
convolutions follows the order of those cfg files, so :mod:`fsnet.models.components.darknet_weights` can read
the published ``.weights`` files layer by layer.

Backbone stage ``[width, blocks, downsample]``:
    ``conv``: a 3x3 stride-2 convolution to ``width``, then ``blocks`` Darknet residual blocks
    (1x1 to width/2, 3x3 back to width, added); ``maxpool``: a 2x2 stride-2 max pool, then a 3x3 convolution;
    ``maxpool1``: a 2x2 stride-1 max pool (padded right/bottom, as Darknet does), then a 3x3 convolution.
Head ``{convs: [[k, width], ...], head: [[k, width], ...], lateral: width | null}``, coarsest scale first:
    ``convs`` run on the tap (concatenated with the upsampled lateral of the coarser head); ``head`` and a 1x1
    output convolution give ``anchors_per_scale * (5 + num_classes)`` channels; ``lateral`` (1x1) + 2x nearest
    upsampling feeds the next finer head.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from fsnet.models.components.batchnorm_folding import fold_batchnorms_

DOWNSAMPLE_KINDS: tuple[str, ...] = ("conv", "maxpool", "maxpool1")
LEAKY_SLOPE = 0.1
"""Darknet's leaky ReLU."""


class ConvBNLeaky(nn.Sequential):
    """Darknet convolution: conv (no bias) + BatchNorm + leaky ReLU 0.1, 'same' padding."""

    linear_bn_pairs = (("0", "1"),)  # see fsnet.models.components.batchnorm_folding

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1) -> None:
        super().__init__(nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False),
                         nn.BatchNorm2d(c_out), nn.LeakyReLU(LEAKY_SLOPE, inplace=True))


class Residual(nn.Module):
    """Darknet-53 residual block: x + conv3x3(conv1x1(x)), the 1x1 halving the width."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.reduce = ConvBNLeaky(width, width // 2, 1)
        self.expand = ConvBNLeaky(width // 2, width, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.expand(self.reduce(x))


class MaxPoolStride1(nn.Module):
    """Darknet's ``size=2 stride=1`` max pool: keeps the size, the window reaching right/bottom."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(F.pad(x, (0, 1, 0, 1), mode="replicate"), 2, 1)


def _stage(c_in: int, width: int, blocks: int, downsample: str) -> tuple[nn.Sequential, int]:
    """One backbone stage and its stride."""
    if downsample == "conv":
        layers: list[nn.Module] = [ConvBNLeaky(c_in, width, 3, stride=2)]
        layers += [Residual(width) for _ in range(blocks)]
        return nn.Sequential(*layers), 2
    if blocks:
        raise ValueError(f"backbone stage [{width}, {blocks}, {downsample}]: residual blocks need downsample conv")
    pool = nn.MaxPool2d(2, 2) if downsample == "maxpool" else MaxPoolStride1()
    return nn.Sequential(pool, ConvBNLeaky(c_in, width, 3)), 2 if downsample == "maxpool" else 1


def _conv_stack(c_in: int, spec: Sequence[Sequence[int]], where: str) -> tuple[nn.Sequential, int]:
    layers = []
    for item in spec:
        if len(item) != 2:
            raise ValueError(f"{where}: expected [kernel, width] pairs, got {list(item)}")
        kernel, width = int(item[0]), int(item[1])
        layers.append(ConvBNLeaky(c_in, width, kernel))
        c_in = width
    return nn.Sequential(*layers), c_in


class YOLOv3(nn.Module):
    """YOLOv3-family detector network.

    Args:
        num_classes: object classes (6 for NOCS).
        stem: width of the first 3x3 convolution (stride 1).
        stages: backbone stages ``[width, blocks, downsample]`` (see the module docstring).
        taps: indices of the stages feeding the heads, finest first (e.g. ``[2, 3, 4]`` for Darknet-53).
        heads: one spec per tap, COARSEST first (Darknet's order).
        anchors_per_scale: anchors per scale.
        anchors: (S, A, 2) anchor (width, height) in input pixels, finest scale first; None: unset (zeros),
            to be filled from the training boxes (k-means) before training.

    Input ``(B, 3, H, W)`` float RGB in [0, 1], H and W multiples of the largest stride. Output: one raw tensor
    per scale, finest first, ``(B, A, H_s, W_s, 5 + num_classes)``: x, y, w, h offsets, objectness logit,
    class logits (see :mod:`fsnet.models.components.yolo_boxes`).
    """

    def __init__(self, num_classes: int, stem: int, stages: Sequence[Sequence[Any]], taps: Sequence[int],
                 heads: Sequence[dict[str, Any]], anchors_per_scale: int = 3,
                 anchors: Sequence[Sequence[Sequence[float]]] | None = None) -> None:
        super().__init__()
        if num_classes < 1 or anchors_per_scale < 1:
            raise ValueError(f"num_classes and anchors_per_scale must be >= 1, got {num_classes}, "
                             f"{anchors_per_scale}")
        taps = [int(t) for t in taps]
        if len(heads) != len(taps) or sorted(taps) != taps or len(set(taps)) != len(taps) \
                or not all(0 <= t < len(stages) for t in taps):
            raise ValueError(f"taps {taps}: expected increasing stage indices < {len(stages)}, one per head "
                             f"({len(heads)} heads)")
        self.num_classes, self.anchors_per_scale = int(num_classes), int(anchors_per_scale)
        self.taps = taps
        self.channels_last = False  # set by fused_for_inference
        self.stem = ConvBNLeaky(3, int(stem), 3)
        c, stride = int(stem), 1
        self.stages = nn.ModuleList()
        tap_channels, strides = [], []
        for i, spec in enumerate(stages):
            if len(spec) != 3 or spec[2] not in DOWNSAMPLE_KINDS:
                raise ValueError(f"backbone stage {i}: expected [width, blocks, one of {DOWNSAMPLE_KINDS}], "
                                 f"got {list(spec)}")
            stage, s = _stage(c, int(spec[0]), int(spec[1]), str(spec[2]))
            self.stages.append(stage)
            c, stride = int(spec[0]), stride * s
            if i in taps:
                tap_channels.append(c)
                strides.append(stride)
        self.strides: list[int] = strides  # finest first
        outputs = self.anchors_per_scale * (5 + self.num_classes)
        self.neck_convs, self.head_convs, self.outputs, self.laterals = (nn.ModuleList() for _ in range(4))
        lateral_c = 0
        for j, spec in enumerate(heads):  # coarsest first
            unknown = set(spec) - {"convs", "head", "lateral"}
            if unknown:
                raise ValueError(f"head {j}: unknown keys {sorted(unknown)}")
            c_in = tap_channels[len(heads) - 1 - j] + lateral_c
            convs, c_neck = _conv_stack(c_in, spec.get("convs") or [], f"head {j} convs")
            head, c_head = _conv_stack(c_neck, spec.get("head") or [], f"head {j} head")
            self.neck_convs.append(convs)
            self.head_convs.append(head)
            self.outputs.append(nn.Conv2d(c_head, outputs, 1))
            lateral = spec.get("lateral")
            last = j == len(heads) - 1
            if (lateral is None) != last:
                raise ValueError(f"head {j}: every head but the finest needs a lateral width (and the finest none)")
            self.laterals.append(ConvBNLeaky(c_neck, int(lateral), 1) if not last else nn.Identity())
            lateral_c = int(lateral) if not last else 0
        shape = (len(taps), self.anchors_per_scale, 2)
        if anchors is None:
            self.register_buffer("anchors", torch.zeros(shape))
        else:
            self.register_buffer("anchors", torch.as_tensor(anchors, dtype=torch.float32))
            if tuple(self.anchors.shape) != shape or not bool((self.anchors > 0).all()):
                raise ValueError(f"anchors: expected positive (scales, anchors_per_scale, 2) = {shape}, "
                                 f"got shape {tuple(self.anchors.shape)}")

    @property
    def has_anchors(self) -> bool:
        return bool((self.anchors > 0).all())

    def set_anchors(self, anchors: torch.Tensor) -> None:
        """Set the (S, A, 2) anchors (input pixels, finest scale first)."""
        anchors = torch.as_tensor(anchors, dtype=self.anchors.dtype).reshape(self.anchors.shape)
        if not bool((anchors > 0).all()):
            raise ValueError("anchors must be positive")
        self.anchors.copy_(anchors)

    def init_output_biases(self, image_hw: Sequence[int], objects_per_image: float = 8.0) -> None:
        """Prior-probability bias initialisation (as YOLOv5 does): objectness starts near
        ``objects_per_image`` objects per image spread over the cells, class scores near uniform."""
        h, w = image_hw
        with torch.no_grad():
            for j, conv in enumerate(self.outputs):
                stride = self.strides[len(self.outputs) - 1 - j]
                bias = conv.bias.view(self.anchors_per_scale, 5 + self.num_classes)
                bias[:, 4] = torch.log(torch.tensor(objects_per_image / ((h / stride) * (w / stride))))
                bias[:, 5:] = torch.log(torch.tensor(0.6 / max(self.num_classes - 0.99, 1e-3)))

    def darknet_layers(self) -> list[tuple[nn.Conv2d, nn.BatchNorm2d | None]]:
        """Every convolution (with its BatchNorm, if any) in the order of Darknet's cfg/weights files."""
        convs: list[tuple[nn.Conv2d, nn.BatchNorm2d | None]] = []

        def add(module: nn.Module) -> None:
            for m in module.modules():
                if isinstance(m, ConvBNLeaky):
                    convs.append((m[0], m[1]))

        add(self.stem)
        for stage in self.stages:
            add(stage)
        for convs_j, head_j, out_j, lateral_j in zip(self.neck_convs, self.head_convs, self.outputs,
                                                     self.laterals, strict=True):
            add(convs_j)
            add(head_j)
            convs.append((out_j, None))
            add(lateral_j)
        return convs

    def fused_for_inference(self) -> YOLOv3:
        """A copy for deployment: every BatchNorm folded into its convolution (eval-mode statistics), the
        weights in channels-last memory order (faster convolutions and pooling on CPU). Same outputs as
        ``self.eval()`` up to float rounding; not for training."""
        fused = fold_batchnorms_(copy.deepcopy(self).eval())
        fused.channels_last = True
        return fused.to(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected (B, 3, H, W), got {tuple(images.shape)}")
        step = max(self.strides)
        if images.shape[2] % step or images.shape[3] % step:
            raise ValueError(f"images: H and W must be multiples of {step}, got {tuple(images.shape[2:])}")
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        x = self.stem(images)
        taps = []
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i in self.taps:
                taps.append(x)
        outs, lateral = [], None
        for j in range(len(self.outputs)):  # coarsest first
            x = taps[len(taps) - 1 - j]
            if lateral is not None:
                x = torch.cat([F.interpolate(lateral, size=x.shape[2:], mode="nearest"), x], dim=1)
            x = self.neck_convs[j](x)
            out = self.outputs[j](self.head_convs[j](x))
            b, _, h, w = out.shape
            outs.append(out.view(b, self.anchors_per_scale, 5 + self.num_classes, h, w).permute(0, 1, 3, 4, 2))
            lateral = self.laterals[j](x) if j < len(self.outputs) - 1 else None
        return outs[::-1]
