"""How noisy is the validation score that picks the tested checkpoint, and how many frames keep it stable?

Two measurements on a finished ``fsnet-train`` run (its folder: ``.hydra/config.yaml``, ``checkpoints/``,
``tensorboard/``), both on the run's own validation frames (whole training scenes held out; never the test
split):

1. Epoch-to-epoch: the run's logged ``val/score`` per epoch; the mean absolute change between consecutive
   epochs over the second half of training, where the weights change little.
2. Sampling: the tested checkpoint scored on the first ``k`` validation frames for several evaluation seeds
   (the per-object point sampling); the standard deviation over seeds for each ``k``. Frames and sampling are
   the only randomness at fixed weights, so this is the part of (1) that more frames would remove.

The last line compares the sampling noise at the run's full validation set with the noise at the smallest
``k`` (a ratio; about sqrt(full / k) when the noise is per-frame sampling).

Usage::

    python experiments/val_noise.py logs/med5/runs/<time> [--frames 10 20 40] [--seeds 5]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fsnet.cli.train import datamodule_config
from fsnet.models.fsnet_module import FSNetModule
from fsnet.reporting.run_metrics import tested_checkpoint


def epoch_scores(run: Path) -> list[float]:
    """The run's ``val/score`` per validation, in order (TensorBoard event files)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    scores: list[tuple[int, float]] = []
    for events in sorted((run / "tensorboard").glob("version_*")):
        acc = EventAccumulator(str(events))
        acc.Reload()
        if "val/score" in acc.Tags()["scalars"]:
            scores.extend((e.step, e.value) for e in acc.Scalars("val/score"))
    return [v for _, v in sorted(scores)]


def sampling_scores(run: Path, frames: list[int], seeds: int) -> tuple[int, dict[int, list[float]]]:
    """(validation frames of the run, {k: [score per seed]}): the tested checkpoint on the first k of them."""
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    module: FSNetModule = instantiate(cfg.model, _convert_="all")
    state = torch.load(tested_checkpoint(run), map_location="cpu", weights_only=True)["state_dict"]
    module.load_state_dict(state)
    out: dict[int, list[float]] = {}
    full = 0
    for seed in range(seeds):
        data = {**datamodule_config(cfg), "seed": seed, "num_workers": 0, "persistent_workers": False}
        dm = instantiate(data, _convert_="all")
        held = dm.split_frames("validate")["val"]
        full = len(held)
        for k in [*frames, full]:
            if k > full:
                continue
            dm.val_set = dm.build_dataset(dm.val_split, held[:k], dm.val_cfg, train=False)
            trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False,
                                enable_model_summary=False, accelerator="cpu", devices=1)
            result = trainer.validate(module, datamodule=dm, verbose=False)
            out.setdefault(k, []).append(100 * float(result[0]["val/score"]))
    return full, out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="an fsnet-train run folder")
    parser.add_argument("--frames", type=int, nargs="+", default=[10, 20])
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args(argv)

    scores = [100 * v for v in epoch_scores(args.run)]
    late = scores[len(scores) // 2:]
    changes = [abs(b - a) for a, b in zip(late, late[1:], strict=False)]
    print(f"val/score per epoch (percent): {', '.join(f'{v:.1f}' for v in scores)}")
    if changes:
        print(f"epoch-to-epoch change over the second half: mean |delta| {statistics.mean(changes):.2f} points")
    full, by_k = sampling_scores(args.run, args.frames, args.seeds)
    for k, values in sorted(by_k.items()):
        print(f"{k:4d} validation frames: score {statistics.mean(values):.2f} +- {statistics.stdev(values):.2f} "
              f"(std over {len(values)} sampling seeds)")
    smallest = min(by_k)
    print(f"sampling std at {full} frames: {statistics.stdev(by_k[full]):.2f} points; "
          f"{statistics.stdev(by_k[smallest]) / max(statistics.stdev(by_k[full]), 1e-9):.2f}x smaller than at "
          f"{smallest} frames")


if __name__ == "__main__":
    main()
