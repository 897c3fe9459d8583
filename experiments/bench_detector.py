"""Speed of the 2D detectors on CPU: ms per 640x480 frame for YOLOv3 and YOLOv3-tiny.

For each variant (built from ``conf/model/detector/``, 6 classes) the run measures, at the given thread count:
the network's FLOPs at the input size (``torch.utils.flop_counter``: convolutions and matmuls), the time of
a forward pass at batch 1 (median over repeats) of the training-time network (the baseline) and of its
deployment form (:meth:`~fsnet.models.components.yolo.YOLOv3.fused_for_inference`: BatchNorm folded,
channels-last), the post-processing (decoding, threshold 0.25, NMS, centre pixels), and the machine's fp32
matrix-multiply rate in the same run; it prints the achieved fraction of that rate, i.e. the ratio of the
FLOP-implied time to the measured one. The headline (deployment form) is printed last.

Usage::

    python experiments/bench_detector.py                 # 480x640 (a NOCS frame, no resize), 2 threads
    python experiments/bench_detector.py --size 256 320  # the CPU schedules' half resolution
"""

from __future__ import annotations

import argparse

import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate

from fsnet.models.components.yolo_postprocess import postprocess
from fsnet.utils.config import compose_config
from fsnet.utils.timing import count_flops, matmul_rate, time_call

VARIANTS: tuple[str, ...] = ("yolov3_tiny", "yolov3")


def build(variant: str, image_hw: tuple[int, int]) -> torch.nn.Module:
    cfg = compose_config("train", [f"model=detector/{variant}"])
    GlobalHydra.instance().clear()
    net = instantiate(cfg.model.net)
    if not net.has_anchors:  # k-means anchors come from data in training; any positive ones time the same
        net.set_anchors(torch.tensor([10.0, 14.0, 23, 27, 37, 58, 81, 82, 135, 169, 344, 319])[:net.anchors.numel()])
    net.init_output_biases(image_hw)
    return net.eval()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    h, w = args.size
    rate = matmul_rate()
    print(f"threads {args.threads}, input {h}x{w}; fp32 matmul rate {rate:.1f} GFLOP/s")
    rows = []
    for variant in args.variants:
        net = build(variant, (h, w))
        image = torch.rand(1, 3, h, w)
        fused = net.fused_for_inference()
        with torch.no_grad():
            gflop = count_flops(lambda net=net, image=image: net(image)) / 1e9
            plain = time_call(lambda net=net, image=image: net(image), args.repeats)[0]
            forward = time_call(lambda fused=fused, image=image: fused(image), args.repeats)[0]
            outputs = fused(image)
            post = time_call(lambda net=net, outputs=outputs: postprocess(outputs, net.anchors, net.strides, 0.25),
                             args.repeats)[0]
        implied = gflop / rate
        params = sum(p.numel() for p in net.parameters()) / 1e6
        rows.append((variant, params, gflop, forward, post, implied))
        print(f"{variant:12s} {params:6.2f} M params  {gflop:7.2f} GFLOP  forward {plain * 1e3:7.1f} ms plain, "
              f"{forward * 1e3:7.1f} ms fused ({plain / forward:.2f}x)  post-processing {post * 1e3:5.1f} ms  "
              f"FLOP-implied {implied * 1e3:7.1f} ms  achieved {implied / forward:5.1%} of the matmul rate")
    print("headline:", "; ".join(f"{v} {(f + p) * 1e3:.0f} ms/frame ({g:.1f} GFLOP, {i / f:.0%} of the "
                                 f"{rate:.0f} GFLOP/s matmul rate)" for v, _, g, f, p, i in rows))


if __name__ == "__main__":
    main()
