"""Read and write Darknet ``.weights`` files (``yolov3.weights``, ``yolov3-tiny.weights``, ``darknet53.conv.74``).

Format: a header of int32 ``major, minor, revision`` and the number of images seen (int64 when
``major * 10 + minor >= 2``, else int32), then float32 values, convolution by convolution in cfg order
(:meth:`fsnet.models.components.yolo.YOLOv3.darknet_layers`): with BatchNorm ``beta, gamma, running mean,
running variance, kernel``; without (the output convolutions) ``bias, kernel``; kernels (out, in, kh, kw).

Fine-tuning from COCO: the COCO files' output convolutions have 3 * (5 + 80) = 255 channels. The loader
infers the file's class count from the file size and skips output convolutions whose shape differs (they
keep their initialisation); files that stop at a layer boundary (``darknet53.conv.74``: the backbone) load
the layers they hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

HEADER_DTYPE = np.int32


@dataclass
class DarknetLoadReport:
    """What :func:`load_darknet_weights` did."""

    loaded: int = 0
    skipped: list[int] = field(default_factory=list)   # layer indices left at their initialisation
    file_classes: int | None = None
    seen: int = 0


def _layer_sizes(conv: nn.Conv2d, bn: nn.BatchNorm2d | None, out_channels: int | None = None) -> int:
    out = conv.out_channels if out_channels is None else out_channels
    kernel = out * conv.in_channels * conv.kernel_size[0] * conv.kernel_size[1]
    return kernel + (4 * out if bn is not None else out)


def read_darknet_file(path: str | Path) -> tuple[dict[str, int], np.ndarray]:
    """Header and float32 payload of a ``.weights`` file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: Darknet weights file missing")
    data = path.read_bytes()
    if len(data) < 16:
        raise ValueError(f"{path}: too short for a Darknet weights header ({len(data)} bytes)")
    major, minor, revision = np.frombuffer(data[:12], dtype=HEADER_DTYPE).tolist()
    wide = major * 10 + minor >= 2 and major < 1000 and minor < 1000
    end = 20 if wide else 16
    seen = int(np.frombuffer(data[12:end], dtype=np.int64 if wide else np.int32)[0])
    if (len(data) - end) % 4:
        raise ValueError(f"{path}: payload of {len(data) - end} bytes is not a whole number of float32 values")
    return ({"major": major, "minor": minor, "revision": revision, "seen": seen},
            np.frombuffer(data[end:], dtype=np.float32))


def _infer_file_classes(layers: list[tuple[nn.Conv2d, nn.BatchNorm2d | None]], total: int,
                        anchors_per_scale: int) -> int | None:
    """Class count that makes a complete file of ``total`` values, if any (output convs = no BatchNorm)."""
    fixed = sum(_layer_sizes(c, b) for c, b in layers if b is not None)
    per_channel = sum(c.in_channels * c.kernel_size[0] * c.kernel_size[1] + 1 for c, b in layers if b is None)
    rest = total - fixed
    if per_channel == 0 or rest <= 0 or rest % per_channel:
        return None
    channels = rest // per_channel
    if channels % anchors_per_scale or channels // anchors_per_scale <= 5:
        return None
    return channels // anchors_per_scale - 5


def load_darknet_weights(net: nn.Module, path: str | Path) -> DarknetLoadReport:
    """Copy a Darknet weights file into ``net`` (a :class:`~fsnet.models.components.yolo.YOLOv3`).

    Raises:
        ValueError: the file matches neither the whole architecture (with any class count) nor a prefix
            of its layers; the message gives both sizes.
    """
    header, values = read_darknet_file(path)
    layers = net.darknet_layers()
    report = DarknetLoadReport(seen=header["seen"])
    file_classes = _infer_file_classes(layers, len(values), net.anchors_per_scale)
    report.file_classes = file_classes
    expected = sum(_layer_sizes(c, b) for c, b in layers)
    offset = 0
    for i, (conv, bn) in enumerate(layers):
        out = conv.out_channels
        if bn is None and file_classes is not None:
            out = net.anchors_per_scale * (5 + file_classes)
        size = _layer_sizes(conv, bn, out)
        if offset + size > len(values):
            if offset == len(values) and file_classes is None:
                break  # a prefix file (e.g. the backbone only) ends here
            raise ValueError(f"{path}: {len(values)} float values; the network needs {expected} for all its "
                             f"layers (layer {i} would end at {offset + size})")
        chunk = values[offset:offset + size]
        offset += size
        if out != conv.out_channels:
            report.skipped.append(i)
            continue
        with torch.no_grad():
            parts = [bn.bias, bn.weight, bn.running_mean, bn.running_var] if bn is not None else [conv.bias]
            start = 0
            for tensor in [*parts, conv.weight]:
                n = tensor.numel()
                tensor.copy_(torch.from_numpy(chunk[start:start + n].copy()).view_as(tensor))
                start += n
        report.loaded += 1
    if offset != len(values):
        raise ValueError(f"{path}: {len(values) - offset} float values left after the network's {len(layers)} "
                         "layers: the file belongs to another architecture")
    return report


def save_darknet_weights(net: nn.Module, path: str | Path, seen: int = 0) -> Path:
    """Write ``net`` (a :class:`~fsnet.models.components.yolo.YOLOv3`) as a Darknet weights file
    (header version 0.2.0, int64 ``seen``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    chunks = [np.array([0, 2, 0], dtype=HEADER_DTYPE).tobytes(), np.array([seen], dtype=np.int64).tobytes()]
    for conv, bn in net.darknet_layers():
        parts = [bn.bias, bn.weight, bn.running_mean, bn.running_var] if bn is not None else [conv.bias]
        for tensor in [*parts, conv.weight]:
            chunks.append(tensor.detach().cpu().float().numpy().astype(np.float32).tobytes())
    path.write_bytes(b"".join(chunks))
    return path
