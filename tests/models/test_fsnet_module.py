"""FSNetModule: which object mask the rotation and residual heads get in training and in evaluation."""

from __future__ import annotations

import functools

import pytest
import torch

from fsnet.models.fsnet_module import FSNetModule
from fsnet.models.losses import FSNetLoss


@pytest.mark.parametrize("heads_on_gt_mask", [True, False])
def test_heads_get_the_mask_the_switch_names_in_training_and_the_predicted_one_in_evaluation(
    tiny_fsnet, heads_on_gt_mask
):
    torch.manual_seed(0)
    module = FSNetModule(tiny_fsnet(), FSNetLoss(), functools.partial(torch.optim.Adam, lr=1e-3),
                         heads_on_gt_mask=heads_on_gt_mask)
    batch = {"points": torch.randn(2, 256, 3) * 0.05 + torch.tensor([0.0, 0.0, 0.6]),
             "category": torch.tensor([0, 4]), "labels": (torch.rand(2, 256) > 0.5).long()}
    truth = batch["labels"] == 1
    for training in (True, False):
        out = module.train(training)(batch)
        predicted = out["seg_logits"][..., 1] > out["seg_logits"][..., 0]
        assert not torch.equal(predicted, truth)  # else the test could not tell the masks apart
        expected = truth if training and heads_on_gt_mask else predicted
        assert torch.equal(out["head_mask"], expected | ~expected.any(dim=1, keepdim=True))
