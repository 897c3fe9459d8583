"""``fsnet-eval``: evaluate a trained FS-Net (and detector) on a test split (Hydra app, ``conf/eval.yaml``).

Examples::

    fsnet-eval pose_ckpt=logs/med5/runs/<time>/checkpoints/last.ckpt data.root=data/synthetic
    fsnet-eval pose_ckpt=... boxes=detector detector_ckpt=logs/detector_tiny/runs/<time>/checkpoints/last.ckpt
    fsnet-eval pose_ckpt=... boxes=detections data.detections=.../detections_test.json
    fsnet-eval pose_ckpt=... data=nocs data.root=/path/to/NOCS out=eval/nocs_real   # only Real/test is needed
    fsnet-eval pose_ckpt=logs/linemod/runs/<time>/checkpoints/last.ckpt data=linemod_synthetic

The data config's DataModule class chooses the evaluation (:data:`EVALUATIONS`): a NOCS-layout split
(:mod:`fsnet.inference.nocs_eval`: ``out/results/*.pkl`` NOCS result files, ``metrics.json``, ``timing.json``,
``curves.png``, ``poses/*.png``) or a BOP folder's test targets (:mod:`fsnet.inference.bop_eval`:
``results.csv``, ``metrics.json`` (ADD(-S)), ``timing.json``, ``poses/*.png``). Either prints its tables as
``fsnet-train`` does.
"""

from __future__ import annotations

import os

# As fsnet-train: idle OpenMP threads must not spin while the data side works.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import importlib  # noqa: E402
import sys  # noqa: E402
from types import ModuleType  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from fsnet.utils.config import CONFIG_DIR  # noqa: E402

EVALUATIONS: dict[str, str] = {
    "fsnet.data.nocs_datamodule.NocsDataModule": "fsnet.inference.nocs_eval",
    "fsnet.data.linemod_datamodule.LinemodDataModule": "fsnet.inference.bop_eval",
}
"""The data config's DataModule class (``data._target_``) -> the module whose ``evaluate_config`` evaluates it."""


def evaluation_of(data: DictConfig) -> ModuleType:
    """The evaluation module of the data config's kind (:data:`EVALUATIONS`): its ``evaluate_config(cfg,
    estimator)`` evaluates, its ``HAS_OBJECT_MODELS`` says whether the data root holds every object's model
    (what the ICP refinement fits).

    Raises:
        ValueError: a data config of another kind (whole frames for the detector, say).
    """
    target = data.get("_target_")
    if target not in EVALUATIONS:
        raise ValueError(f"data: fsnet-eval evaluates the per-object data configs ({', '.join(EVALUATIONS)}), "
                         f"got data._target_={target!r}")
    return importlib.import_module(EVALUATIONS[target])


def evaluate(cfg: DictConfig):
    """Run ``conf/eval.yaml``'s evaluation; returns :class:`fsnet.inference.split_run.EvalResult`."""
    import torch

    from fsnet.inference.pose_estimator import PoseEstimator
    from fsnet.inference.split_run import BOX_SOURCES

    boxes = cfg.boxes
    if boxes not in BOX_SOURCES:  # every argument checked before the networks load
        raise ValueError(f"boxes: expected one of {BOX_SOURCES}, got {boxes!r}")
    if boxes == "detector" and not cfg.get("detector_ckpt"):
        raise ValueError("boxes=detector needs the detector checkpoint: detector_ckpt=PATH")
    if boxes == "detections" and not cfg.data.get("detections"):
        raise ValueError("boxes=detections needs a detections file: data.detections=PATH")
    evaluation = evaluation_of(cfg.data)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    if cfg.get("retain_freed_memory", False):
        from fsnet.utils.allocator import retain_freed_memory

        retain_freed_memory()
    test_time = OmegaConf.to_container(cfg.test_time, resolve=True) if cfg.get("test_time") else None
    models = cfg.data.root if evaluation.HAS_OBJECT_MODELS else None
    estimator = PoseEstimator.from_checkpoints(cfg.pose_ckpt, cfg.detector_ckpt if boxes == "detector" else None,
                                               device=cfg.device, fuse=cfg.fuse, test_time=test_time,
                                               object_models=models, precision=cfg.precision)
    result = evaluation.evaluate_config(cfg, estimator)
    fps = result.timing["frames_per_second"]
    print("\n" + result.text)
    print(f"\n{result.timing['frames']} frames, {fps:.1f} frames/s end to end ({result.timing['device']}, "
          f"{result.timing['torch_threads']} threads); wrote {result.out}", file=sys.stderr)
    return result


@hydra.main(config_path=str(CONFIG_DIR), config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """Bad arguments, checkpoints and data files end in one line naming the problem (exit status 2)."""
    try:
        evaluate(cfg)
    except (ValueError, FileNotFoundError) as err:  # CheckpointError and the readers' errors included
        print(f"fsnet-eval: error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
