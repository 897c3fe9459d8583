"""End-to-end speed of pose estimation on 640x480 RGB-D frames, and the pipeline's overhead over its networks.

A small synthetic test split (640x480, 5 annotated objects per frame) is generated in a temporary folder. For
each shape-network width (``fsnet``: the paper's, ``fsnet_small``: 1/4) a :class:`fsnet.inference.PoseEstimator`
with YOLOv3-tiny (320 letterbox: 640x480 into 256x320) runs every frame: the detector on the colour image (the
``detect`` stage: letterbox, forward, decoding, NMS, centre pixels), then the point extraction, the shape network
on all objects of the frame as one batch and the post-processing, on the frame's ground-truth boxes (the objects a
trained detector finds; a randomly initialised one finds random boxes). Networks are randomly initialised (the
speed does not depend on the weights) and in their deployment form (``fused_for_inference``).

In the same run, paired frame by frame, the two networks alone at the same batch sizes: YOLOv3-tiny's forward on
the frame's input tensor and the shape network's forward on a batch of as many objects. The overhead ratio is
end-to-end time / (detector forward + shape-network forward), summed over the frames; it is printed last.

Usage::

    python experiments/bench_pipeline.py                       # 12 frames, both widths, 2 threads
    python experiments/bench_pipeline.py --frames 24 --widths fsnet --repeats 2
    python experiments/bench_pipeline.py --device cuda          # the networks on a GPU (points stay on the CPU)
    python experiments/bench_pipeline.py --precisions float32 bfloat16   # the networks in each, one run

With several ``--precisions`` each width runs in each format in turn (the estimator's ``precision``; the networks
alone at the same one), so the formats' frame rates compare within one run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the commands run (fsnet-eval, fsnet-predict)

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from hydra.core.global_hydra import GlobalHydra  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from fsnet.data.components.letterbox import letterbox_input  # noqa: E402
from fsnet.data.components.nocs_objects import NocsObjectDataset  # noqa: E402
from fsnet.data.components.points import PointConfig  # noqa: E402
from fsnet.inference.frame_poses import STAGES  # noqa: E402
from fsnet.inference.pose_estimator import PoseEstimator  # noqa: E402
from fsnet.inference.precision import PRECISIONS, network_precision  # noqa: E402
from fsnet.synth.generate import generate_dataset  # noqa: E402
from fsnet.utils.allocator import retain_freed_memory  # noqa: E402
from fsnet.utils.config import compose_app_config, compose_config  # noqa: E402

WIDTHS: tuple[str, ...] = ("fsnet", "fsnet_small")
DETECTOR_INPUT: tuple[int, int] = (256, 320)
TINY_ANCHORS = [10.0, 14.0, 23, 27, 37, 58, 81, 82, 135, 169, 344, 319]  # Darknet's yolov3-tiny (416 px)


def make_frames(root: Path, frames: int) -> NocsObjectDataset:
    """A test split of ``frames`` 640x480 frames with 5 annotated objects each."""
    generate_dataset(compose_app_config("synth", [
        f"root={root}", "train_frames=1", f"test_frames={frames}", "frames_per_scene=4", "workers=1",
        "progress=false", "scene.objects=[5,5]", "models.train_per_category=1", "models.test_per_category=2"]))
    GlobalHydra.instance().clear()
    test_points = compose_config("train", [f"data.root={root}"]).data.test_points
    GlobalHydra.instance().clear()
    points = PointConfig.from_mapping(OmegaConf.to_container(test_points, resolve=True))
    return NocsObjectDataset(root, "test", points=points)


def build_estimator(width: str, points: PointConfig, device: torch.device,
                    precision: str = "float32") -> PoseEstimator:
    """Randomly initialised networks of the given shape-network width and YOLOv3-tiny, in an estimator."""
    cfg = compose_config("train", [f"model={width}"])
    GlobalHydra.instance().clear()
    pose = instantiate(cfg.model, _convert_="all")
    cfg = compose_config("train", ["+experiment=detector_tiny"])
    GlobalHydra.instance().clear()
    detector = instantiate(cfg.model, _convert_="all")
    detector.net.set_anchors(torch.tensor(TINY_ANCHORS) * (DETECTOR_INPUT[1] / 416))
    detector.net.init_output_biases(DETECTOR_INPUT)
    return PoseEstimator(pose, points, detector=detector, detector_image_size=DETECTOR_INPUT, device=device,
                         fuse=True, precision=precision)


def run_frame(estimator: PoseEstimator, dataset: NocsObjectDataset, f: int, image: np.ndarray,
              depth: np.ndarray) -> dict[str, float]:
    """One frame end to end: the detector, then the pose stages on the frame's objects; ms per stage."""
    start = time.perf_counter()
    estimator.detect(image)
    detect_ms = 1000 * (time.perf_counter() - start)
    queries = [dataset.object_query(int(i)) for i in dataset.items_of_frame(f)]
    poses = estimator.estimate_objects(depth, dataset.K, queries, frame_index=f)
    total = 1000 * (time.perf_counter() - start)
    return {**poses.timings, "detect": detect_ms, "total": total, "objects": len(poses.objects)}


def networks_alone(estimator: PoseEstimator, image: np.ndarray, objects: int, n_points: int,
                   generator: torch.Generator) -> tuple[float, float]:
    """(detector forward ms, shape-network forward ms) at the pipeline's batch sizes (1 frame, ``objects``)."""
    device = estimator.device
    tensor, _ = letterbox_input(image, DETECTOR_INPUT)
    points = torch.randn(objects, n_points, 3, generator=generator) * 0.05 + torch.tensor([0.05, -0.02, 0.7])
    category = torch.randint(0, 6, (objects,), generator=generator)
    tensor, points, category = tensor.to(device), points.to(device), category.to(device)
    with torch.inference_mode():
        estimator.synchronize()
        t0 = time.perf_counter()
        with network_precision(estimator.precision, device):
            estimator.detector.net(tensor[None])
        estimator.synchronize()
        t1 = time.perf_counter()
        if objects:
            with network_precision(estimator.precision, device):
                estimator.pose_model.net(points, category)
        estimator.synchronize()
        t2 = time.perf_counter()
    return 1000 * (t1 - t0), 1000 * (t2 - t1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=1, help="passes over the frames")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--widths", nargs="+", default=list(WIDTHS), choices=WIDTHS)
    parser.add_argument("--device", type=torch.device, default=torch.device("cpu"),
                        help="where the networks run (cpu, cuda); the point extraction stays on the CPU")
    parser.add_argument("--precisions", nargs="+", default=["float32"], choices=list(PRECISIONS),
                        help="the networks' number formats, each measured in turn")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    retain_freed_memory()  # as the commands do
    summary = []
    with tempfile.TemporaryDirectory() as tmp:
        dataset = make_frames(Path(tmp) / "data", args.frames)
        frames = [(f, frame.load_color(), frame.load_depth()) for f, frame in enumerate(dataset.frames)]
        for width, precision in ((w, p) for w in args.widths for p in args.precisions):
            estimator = build_estimator(width, dataset.cfg, args.device, precision)
            generator = torch.Generator().manual_seed(0)
            for f, image, depth in frames[:2]:  # warm-up: kernel loading, allocator, first-call costs
                run_frame(estimator, dataset, f, image, depth)
                networks_alone(estimator, image, 5, dataset.cfg.n_points, generator)
            stages: dict[str, list[float]] = {s: [] for s in (*STAGES, "total")}
            nets: list[tuple[float, float]] = []
            objects = []
            for _ in range(args.repeats):
                for f, image, depth in frames:  # pipeline and networks alone, alternately: the machine drifts
                    timing = run_frame(estimator, dataset, f, image, depth)
                    for s in stages:
                        stages[s].append(timing[s])
                    objects.append(timing["objects"])
                    nets.append(networks_alone(estimator, image, timing["objects"], dataset.cfg.n_points, generator))
            det_ms, shape_ms = (np.asarray(v) for v in zip(*nets, strict=True))
            total = np.asarray(stages["total"])
            ratio = total.sum() / (det_ms.sum() + shape_ms.sum())
            name = width if args.precisions == ["float32"] else f"{width} ({precision})"
            print(f"\n{name} + yolov3_tiny ({DETECTOR_INPUT[0]}x{DETECTOR_INPUT[1]}), {len(total)} frames of 640x480, "
                  f"{np.mean(objects):.1f} objects per frame, {args.threads} threads, networks on {args.device}")
            for s in (*STAGES, "total"):
                v = stages[s]
                print(f"  {s:<8} mean {statistics.fmean(v):7.1f} ms   median {statistics.median(v):7.1f} ms   "
                      f"p90 {np.percentile(v, 90):7.1f} ms")
            print(f"  networks alone: detector forward {det_ms.mean():.1f} ms, shape network forward "
                  f"{shape_ms.mean():.1f} ms (batch of the frame's objects)")
            summary.append((name, 1000.0 / total.mean(), ratio))
    print()
    for name, fps, ratio in summary:
        print(f"{name}: {fps:.2f} frames/s end to end; pipeline / networks alone = {ratio:.3f}x")


if __name__ == "__main__":
    main()
