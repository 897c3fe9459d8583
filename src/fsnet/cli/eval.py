"""``fsnet-eval``: evaluate a trained FS-Net (and detector) on a NOCS-layout split (Hydra app, ``conf/eval.yaml``).

Examples::

    fsnet-eval pose_ckpt=logs/med5/runs/<time>/checkpoints/last.ckpt data.root=data/synthetic
    fsnet-eval pose_ckpt=... boxes=detector detector_ckpt=logs/detector_tiny/runs/<time>/checkpoints/last.ckpt
    fsnet-eval pose_ckpt=... boxes=detections data.detections=.../detections_test.json
    fsnet-eval pose_ckpt=... data=nocs data.root=/path/to/NOCS out=eval/nocs_real   # only Real/test is needed

Writes ``out/results/*.pkl`` (NOCS result files), ``metrics.json``, ``timing.json``, ``curves.png`` and
``poses/*.png`` (:mod:`fsnet.inference.nocs_eval`) and prints the tables as ``fsnet-train`` does.
"""

from __future__ import annotations

import os

# As fsnet-train: idle OpenMP threads must not spin while the data side works.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from fsnet.utils.config import CONFIG_DIR  # noqa: E402


def evaluate(cfg: DictConfig):
    """Run ``conf/eval.yaml``'s evaluation; returns :class:`fsnet.inference.nocs_eval.EvalResult`."""
    import torch

    from fsnet.data.components.nocs_objects import NocsObjectDataset
    from fsnet.formats.detections import load_detections
    from fsnet.formats.nocs import NocsLayout
    from fsnet.inference.nocs_eval import BOX_SOURCES, evaluate_split
    from fsnet.inference.pose_estimator import PoseEstimator

    boxes = cfg.boxes
    if boxes not in BOX_SOURCES:  # every argument checked before the networks load
        raise ValueError(f"boxes: expected one of {BOX_SOURCES}, got {boxes!r}")
    if boxes == "detector" and not cfg.get("detector_ckpt"):
        raise ValueError("boxes=detector needs the detector checkpoint: detector_ckpt=PATH")
    if boxes == "detections" and not cfg.data.get("detections"):
        raise ValueError("boxes=detections needs a detections file: data.detections=PATH")
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    if cfg.get("retain_freed_memory", False):
        from fsnet.utils.allocator import retain_freed_memory

        retain_freed_memory()
    layout = NocsLayout(cfg.data.root)
    estimator = PoseEstimator.from_checkpoints(cfg.pose_ckpt, cfg.detector_ckpt if boxes == "detector" else None,
                                               device=cfg.device, fuse=cfg.fuse)
    intrinsics = cfg.data.get("intrinsics")
    intrinsics = OmegaConf.to_container(intrinsics) if intrinsics is not None else (
        estimator.camera.to_dict() if estimator.camera is not None else None)
    detections = load_detections(cfg.data.detections) if boxes == "detections" else None
    dataset = NocsObjectDataset(layout, cfg.split, points=estimator.points, train=False, detections=detections,
                                intrinsics=intrinsics, seed=estimator.seed, match_iou=cfg.data.get("match_iou", 0.5))
    result = evaluate_split(estimator, dataset, boxes, Path(cfg.out), cfg.draw_frames, progress=cfg.progress)
    fps = result.timing["frames_per_second"]
    print("\n" + result.text)
    print(f"\n{result.timing['frames']} frames, {fps:.1f} frames/s end to end ({result.timing['device']}, "
          f"{result.timing['torch_threads']} threads); wrote {result.out}", file=sys.stderr)
    return result


@hydra.main(config_path=str(CONFIG_DIR), config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
