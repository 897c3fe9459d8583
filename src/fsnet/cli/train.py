"""``fsnet-train``: train and evaluate FS-Net or its 2D detector (Hydra app, ``conf/train.yaml``).

Examples::

    fsnet-train +experiment=med5                          # synthetic default (generated when missing)
    fsnet-train +experiment=med5 +schedule=demo_cpu       # the small CPU run of `make demo`
    fsnet-train data=nocs data.root=/path/to/NOCS trainer=gpu
    fsnet-train -m +experiment=med1,med2,med3,med4,med5   # the ablation sweep
    fsnet-train ckpt_path=logs/med5/runs/<time>/checkpoints/last.ckpt   # resume
    fsnet-train +experiment=detector_tiny +schedule=detector_long_cpu  # the 2D detector (writes detections)
    fsnet-train +experiment=med5 train=false ckpt_path=.../last.ckpt \
        data.test_boxes=detections data.detections=.../detections_test.json   # pose on detector boxes
"""

from __future__ import annotations

import os

# Before torch loads: idle OpenMP threads spin at every barrier by default, and with DataLoader workers (or
# anything else) on the same cores a training step becomes ~10x slower; passive waiting costs ~5 % when idle.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from fsnet.utils.config import CONFIG_DIR, compose_config  # noqa: E402


def ensure_data(cfg: DictConfig) -> None:
    """Generate the synthetic default dataset at ``data.root`` when it is missing and allowed."""
    root = Path(cfg.data.root)
    if (root / "Real").is_dir():
        return
    if not cfg.generate_data:
        raise FileNotFoundError(f"{root}: no NOCS-layout dataset here (expected {root / 'Real'}); "
                                "point data.root at one, or set generate_data=true to generate the default")
    from fsnet.synth.generate import generate_dataset

    print(f"fsnet-train: {root} is missing; generating the synthetic default (preset {cfg.synth_preset})",
          file=sys.stderr)
    synth = compose_config("synth", [f"+preset={cfg.synth_preset}", f"root={root}",
                                     *cfg.get("synth_overrides", [])])
    synth = OmegaConf.to_container(synth, resolve=False)
    synth.pop("hydra", None)
    generate_dataset(OmegaConf.create(synth))


TEST_CHECKPOINTS = ("best", "last")


def train(cfg: DictConfig) -> dict[str, Any]:
    """Fit (optionally resuming) and test; returns the module's last validation/test results."""
    import lightning as L
    from hydra.utils import instantiate

    test_ckpt = cfg.get("test_ckpt", "best")
    if test_ckpt not in TEST_CHECKPOINTS:  # before the training, not after it
        raise ValueError(f"test_ckpt: expected one of {TEST_CHECKPOINTS}, got {test_ckpt!r}")
    if cfg.get("retain_freed_memory", False):
        from fsnet.utils.allocator import retain_freed_memory

        retain_freed_memory()
    L.seed_everything(cfg.seed, workers=True)
    ensure_data(cfg)
    datamodule = instantiate(cfg.data, _convert_="all")  # plain containers: checkpoints load weights_only
    model = instantiate(cfg.model, _convert_="all")
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    if cfg.train:
        trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
    if cfg.test:
        trainer.test(model, datamodule=datamodule, ckpt_path=checkpoint_to_test(cfg, trainer), verbose=False)
        print("\n" + model.format_results("test"))
    return model.last_results


def checkpoint_to_test(cfg: DictConfig, trainer) -> str | None:
    """The weights the test uses: without training ``ckpt_path``'s; after training the best checkpoint by the
    monitored metric (``test_ckpt=best``; the final weights when there is none) or the final weights
    (``test_ckpt=last``). None means the weights in memory, the final ones."""
    if not cfg.train:
        return cfg.get("ckpt_path")
    if cfg.get("test_ckpt", "best") == "last":
        return None
    return getattr(trainer.checkpoint_callback, "best_model_path", "") or None


@hydra.main(config_path=str(CONFIG_DIR), config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from fsnet.callbacks.signal_stop import StoppedBySignal

    try:
        train(cfg)
    except StoppedBySignal as stop:  # SIGTERM / SIGINT: a checkpoint is written, the test skipped
        print(f"fsnet-train: {stop}", file=sys.stderr)
        sys.exit(stop.exit_status)


if __name__ == "__main__":
    main()
