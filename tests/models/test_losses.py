"""FSNetLoss: the paper's terms and weights, lambda_r = 0 for circularly symmetric objects."""

from __future__ import annotations

import pytest
import torch

from fsnet.geometry.boxes import box_corners
from fsnet.geometry.rotation import random_rotation
from fsnet.models.losses import FSNetLoss, cosine_loss


def _batch(b=4, n=32, symmetric=(True, False, True, False)):
    g = torch.Generator().manual_seed(0)
    R = random_rotation(b, generator=g)
    labels = (torch.rand(b, n, generator=g) > 0.3).long()
    points = torch.randn(b, n, 3, generator=g) * 0.05
    return {
        "labels": labels, "recon_target": points * labels[..., None], "R": R, "green": R[:, :, 1],
        "red": R[:, :, 0], "symmetric": torch.tensor(symmetric), "size": torch.rand(b, 3, generator=g) * 0.2 + 0.05,
        "T": torch.randn(b, 3, generator=g) * 0.1, "size_residual": torch.randn(b, 3, generator=g) * 0.01,
    }


def _perfect(batch):
    sign = 2 * batch["labels"] - 1
    logits = torch.stack([-10 * sign, 10 * sign], dim=-1).float()
    return {"seg_logits": logits, "recon": batch["recon_target"].clone(), "green": batch["green"] * 3,
            "red": batch["red"] * 0.5, "translation": batch["T"].clone(),
            "size_residual": batch["size_residual"].clone()}


def test_perfect_outputs_give_near_zero_terms():
    batch = _batch()
    terms = FSNetLoss()(_perfect(batch), batch)
    for name in ("rec", "rot", "res"):
        assert terms[name].abs() < 1e-6, name
    assert terms["seg"] < 1e-3


def test_red_vector_is_ignored_for_symmetric_objects_only():
    batch = _batch()
    out = _perfect(batch)
    loss = FSNetLoss()
    base = loss(out, batch)["rot"]
    wrong_red = dict(out, red=-out["red"])
    # Flipping red costs 2 per asymmetric sample (1 - cos = 2), nothing for symmetric ones.
    assert loss(wrong_red, batch)["rot"] - base == pytest.approx(2 * 2 / 4, abs=1e-5)
    flip_green = dict(out, green=-out["green"])
    assert loss(flip_green, batch)["rot"] - base == pytest.approx(2.0, abs=1e-5)


def test_weights_combine_the_terms():
    batch = _batch()
    out = {k: v + 0.01 * torch.ones_like(v) for k, v in _perfect(batch).items()}
    loss = FSNetLoss(seg=0.001, rec=1.0, rot=0.001, res=1.0)
    terms = loss(out, batch)
    expected = 0.001 * terms["seg"] + terms["rec"] + 0.001 * terms["rot"] + terms["res"]
    assert terms["total"] == pytest.approx(float(expected), rel=1e-6)
    no_rec = FSNetLoss(rec=0.0)(out, batch)
    assert no_rec["total"] == pytest.approx(float(expected - terms["rec"]), rel=1e-6)
    with pytest.raises(ValueError, match="loss weight rot must be >= 0"):
        FSNetLoss(rot=-1)


def test_g2l_corner_loss_is_zero_at_the_true_corners():
    batch = _batch()
    out = _perfect(batch)
    out["corners"] = box_corners(batch["size"]) @ batch["R"].transpose(-1, -2)
    assert FSNetLoss()(out, batch)["rot"] < 1e-12
    out["corners"] = out["corners"] + 0.01
    assert FSNetLoss()(out, batch)["rot"] == pytest.approx(1e-4, rel=1e-4)


def test_cosine_loss_is_scale_invariant():
    v = torch.tensor([[1.0, 2.0, 3.0]])
    assert cosine_loss(5 * v, v).item() == pytest.approx(0.0, abs=1e-6)
    assert cosine_loss(-v, v).item() == pytest.approx(2.0, abs=1e-6)


def test_translation_term_is_relative_to_the_mask_the_heads_used():
    # With the heads on the predicted mask, its centroid differs from the ground-truth object points' one (the
    # sample's t_residual is relative to the latter); the right translation must cost nothing.
    batch = _batch()
    batch["t_residual"] = batch["T"] - (batch["T"] + 0.02)  # T minus the ground-truth points' centroid
    out = _perfect(batch)
    centroid = batch["T"] + torch.tensor([0.03, -0.02, 0.01])  # the predicted mask's centroid
    out.update(centroid=centroid, t_residual=batch["T"] - centroid, translation=batch["T"].clone())
    assert FSNetLoss()(out, batch)["res"] < 1e-12
    out["translation"] = out["translation"] + 0.01
    assert FSNetLoss()(out, batch)["res"] == pytest.approx(1e-4, rel=1e-4)


def test_discrete_symmetries_do_not_punish_an_equivalent_rotation():
    # sample 0: 2-fold about z (an eggbox); sample 1: none (identity padding), the same prediction
    half_z = torch.tensor([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]])
    groups = torch.stack([torch.stack([torch.eye(3), half_z]), torch.stack([torch.eye(3), torch.eye(3)])])
    batch = _batch(b=2, symmetric=(False, False))
    out = _perfect(batch)
    turned = batch["R"] @ half_z  # the equivalent pose R g
    out = dict(out, green=turned[:, :, 1] * 2, red=turned[:, :, 0])
    terms = FSNetLoss()(out, batch, symmetries=groups)
    plain = FSNetLoss()(out, batch)
    # sample 0 costs nothing with its symmetry; sample 1 pays 2 (green) + 2 (red) either way
    assert terms["rot"] == pytest.approx(4.0 / 2, abs=1e-5)
    assert plain["rot"] == pytest.approx(8.0 / 2, abs=1e-5)
    # with groups of one rotation the loss is exactly the plain one
    assert torch.equal(FSNetLoss()(out, batch, symmetries=groups[:, :1])["rot"], plain["rot"])


def test_the_residual_term_is_the_residual_loss_the_residual_module_optimises():
    from fsnet.models.losses import ResidualLoss

    batch = _batch()
    outputs = {**_perfect(batch), "translation": batch["T"] + 0.01, "size_residual": batch["size_residual"] - 0.02}
    residual = ResidualLoss()(outputs, batch)
    assert torch.allclose(residual["translation"], torch.tensor(1e-4)) and torch.allclose(residual["size"],
                                                                                           torch.tensor(4e-4))
    assert torch.equal(FSNetLoss()(outputs, batch)["res"], residual["total"])
    assert torch.allclose(ResidualLoss(translation=2.0, size=0.0)(outputs, batch)["total"], torch.tensor(2e-4))
    with pytest.raises(ValueError, match="residual loss weight size must be >= 0"):
        ResidualLoss(size=-1.0)
