"""ResidualModule: it learns translation and size on its own, takes its masks where it is told to, and is scored
by the translation and size errors per class."""

from __future__ import annotations

import functools
import math

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader

from fsnet.constants import NUM_CATEGORIES
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.models.components.residual_net import ResidualNet
from fsnet.models.losses import ResidualLoss
from fsnet.models.residual_module import ResidualModule

TRANSLATION_BOUND_CM = 0.5
"""What 200 steps on eight samples must bring the mean translation error below (untrained: 2-5 cm)."""


def caps(n: int = 8, points: int = 96, seed: int = 0) -> dict[str, torch.Tensor]:
    """``n`` objects seen from the camera: the near half of a sphere of radius 3-8 cm around T (60 cm-1 m away) in
    2/3 of the points, background around it in the rest. The centroid of the visible cap lies r/2 in front of T,
    so T - centroid is a function of the points' spread the residual net can learn."""
    g = torch.Generator().manual_seed(seed)
    radius = 0.03 + 0.05 * torch.rand(n, generator=g)
    T = torch.stack([0.2 * torch.rand(n, generator=g) - 0.1, 0.2 * torch.rand(n, generator=g) - 0.1,
                     0.6 + 0.4 * torch.rand(n, generator=g)], dim=1)
    k = 2 * points // 3
    direction = torch.nn.functional.normalize(torch.randn(n, k, 3, generator=g), dim=-1)
    direction[..., 2] = -direction[..., 2].abs()  # the half that faces the camera at the origin
    obj = T[:, None] + radius[:, None, None] * direction
    background = T[:, None] + (torch.rand(n, points - k, 3, generator=g) - 0.5) * 0.4
    category = torch.arange(n) % NUM_CATEGORIES
    mean_size = torch.stack([ObjectClasses.nocs().mean_size(int(c)) for c in category]).float()
    size = 2 * radius[:, None].expand(n, 3)
    return {"points": torch.cat([obj, background], dim=1), "category": category,
            "labels": torch.cat([torch.ones(n, k, dtype=torch.long), torch.zeros(n, points - k, dtype=torch.long)], 1),
            "T": T, "size": size, "mean_size": mean_size, "size_residual": size - mean_size,
            "has_target": torch.ones(n, dtype=torch.bool), "dropped": 0}


def loader(batch: dict) -> DataLoader:
    return DataLoader([batch], batch_size=None)


def validated_error(trainer: L.Trainer, module: ResidualModule, batch: dict) -> dict:
    trainer.validate(module, dataloaders=loader(batch), verbose=False)
    return module.last_residual_error["val"]


@pytest.fixture
def one_thread():
    """One intra-op thread: 200 steps of a tiny network are all barrier waits with more (minutes on a busy box)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_the_module_learns_the_translation_of_a_handful_of_samples(one_thread):
    torch.manual_seed(0)
    module = ResidualModule(ResidualNet(res_widths=(16, 32, 64), res_fc_widths=(32, 16), res_dropout=0.0,
                                        num_head_points=64),
                            ResidualLoss(), functools.partial(torch.optim.Adam, lr=1e-2))
    assert module.points_source == "gt" and not module.has_rotation
    batch = caps()
    trainer = L.Trainer(max_steps=200, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    before = validated_error(trainer, module, batch)
    trainer.fit(module, train_dataloaders=loader(batch))
    after = validated_error(trainer, module, batch)
    assert before["translation_error_cm"]["mean"] > 2.0
    assert after["translation_error_cm"]["mean"] < TRANSLATION_BOUND_CM
    assert after["size_error_cm"]["mean"] < before["size_error_cm"]["mean"] / 4
    assert set(after["translation_error_cm"]) == {*ObjectClasses.nocs().names, "mean"}
    assert all(not math.isnan(v) for v in after["translation_error_cm"].values())


def test_the_points_source_must_be_known_and_shape_needs_a_checkpoint():
    parts = (ResidualNet(), ResidualLoss(), functools.partial(torch.optim.Adam, lr=1e-3))
    with pytest.raises(ValueError, match="points_source: expected one of"):
        ResidualModule(*parts, points_source="predicted")
    with pytest.raises(ValueError, match="give model.shape_ckpt"):
        ResidualModule(*parts, points_source="shape")
    assert ResidualModule(*parts, shape_ckpt="s.ckpt").points_source == "shape"
    assert ResidualModule(*parts, shape_ckpt="s.ckpt", points_source="gt").points_source == "gt"
