"""Where a trained FS-Net checkpoint loses accuracy: per-class errors of each predicted quantity.

For every test object (ground-truth boxes) it prints, per category, the median angle between the predicted
and true green (y) and red (x) axes, the translation error (cm), the mean relative size error, and the
fractions of green / red errors under 10 degrees. The red axis is meaningless for the symmetric classes
(bottle, bowl, can): it is listed for completeness.

Usage::

    python experiments/pose_error_breakdown.py CKPT [hydra overrides of the run, e.g. +experiment=med5
        +schedule=long_cpu] [--max-batches N] [--stage val data.val_split=train]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from hydra.utils import instantiate

from fsnet.constants import CATEGORIES
from fsnet.models.prediction import predict_pose
from fsnet.utils.config import compose_config


def axis_angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle in degrees between (B, 3) vectors."""
    cos = torch.nn.functional.cosine_similarity(a, b, dim=-1).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("overrides", nargs="*", help="the run's Hydra overrides (model size, points, data root)")
    parser.add_argument("--max-batches", type=int, default=None)
    parser.add_argument("--stage", choices=("test", "val"), default="test",
                        help="val with data.val_split=train: frames of the training list (fitting vs generalising)")
    args = parser.parse_args(argv)
    cfg = compose_config("train", [*args.overrides, "data.num_workers=0", "data.persistent_workers=false"])
    model = instantiate(cfg.model, _convert_="all")
    model.load_state_dict(torch.load(args.checkpoint, map_location="cpu", weights_only=True)["state_dict"])
    model.eval()
    datamodule = instantiate(cfg.data, _convert_="all")
    datamodule.setup("test" if args.stage == "test" else "fit")
    rows = []
    with torch.no_grad():
        loader = datamodule.test_dataloader() if args.stage == "test" else datamodule.val_dataloader()
        for i, batch in enumerate(loader):
            if args.max_batches is not None and i >= args.max_batches:
                break
            if len(batch["category"]) == 0:
                continue
            pose = predict_pose(model(batch), batch["category"], batch["mean_size"], model.hparams.rotation_method)
            green = axis_angle_deg(pose["R"][:, :, 1], batch["R"][:, :, 1])
            red = axis_angle_deg(pose["R"][:, :, 0], batch["R"][:, :, 0])
            t_cm = (pose["T"] - batch["T"]).norm(dim=-1) * 100
            size = ((pose["size"] - batch["size"]).abs() / batch["size"]).mean(dim=-1)
            rows.append(torch.stack([batch["category"].float(), green, red, t_cm, size], dim=1))
    table = torch.cat(rows).numpy()
    print(f"{'class':8s} {'n':>4s} {'green':>7s} {'red':>7s} {'T cm':>6s} {'size':>6s} {'g<10':>5s} {'r<10':>5s}")
    for c, name in enumerate(CATEGORIES):
        r = table[table[:, 0] == c]
        if len(r):
            med = np.median(r[:, 1:5], axis=0)
            print(f"{name:8s} {len(r):4d} {med[0]:7.1f} {med[1]:7.1f} {med[2]:6.2f} {med[3]:6.3f} "
                  f"{np.mean(r[:, 1] < 10):5.2f} {np.mean(r[:, 2] < 10):5.2f}")
    print(f"all objects: median green {np.median(table[:, 1]):.1f} deg, translation {np.median(table[:, 3]):.2f} cm, "
          f"relative size error {np.median(table[:, 4]):.3f}")


if __name__ == "__main__":
    main()
