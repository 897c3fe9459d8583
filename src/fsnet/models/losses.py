"""FS-Net training loss: L = w_seg L_seg + w_rec L_rec + w_rot L_rot + w_res L_res (paper, Sec. 3.5).

- ``L_seg``: cross entropy of the per-point object/background logits.
- ``L_rec``: Chamfer distance between the reconstructed points of the (ground-truth) object points and the
  observed object points minus T (both metres, camera orientation).
- ``L_rot`` (decoupled head): ``(1 - cos(green)) + lambda_r (1 - cos(red))``, the paper's cosine similarity
  written as a loss to minimise; ``lambda_r = 0`` for circularly symmetric objects (bottle, bowl, can, mug with
  hidden handle), whose red vector is undefined. Objects with discrete symmetries (rotations g of the model with
  R g as good as R, e.g. LINEMOD's eggbox and glue) take the smallest rotation loss over the targets of the
  equivalent rotations R g (the minimum over the set; the targets themselves stay R's), so no
  symmetry-equivalent prediction is punished. G2L head: MSE of the 8 object-centred box corners
  (:func:`~fsnet.models.components.rotation_heads.box_corner_targets`).
- ``L_res``: MSE of the translation and size residuals (metres). The translation residual is relative to the
  centroid of the points the heads used (ground-truth or predicted mask), so its target is ``T - centroid``
  and the term is computed as the MSE of ``translation = centroid + residual`` against ``T``.
Default weights are the paper's 0.001 / 1 / 0.001 / 1 (``conf/model/fsnet.yaml``).

``L_res`` is :class:`ResidualLoss`, the one loss of the residual part: :class:`FSNetLoss` weighs it with the other
three for the joint network, :class:`fsnet.models.residual_module.ResidualModule` optimises it alone.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.models.components.rotation_heads import box_corner_targets
from fsnet.ops.chamfer import chamfer_distance

LOSS_TERMS: tuple[str, ...] = ("seg", "rec", "rot", "res")
RESIDUAL_TERMS: tuple[str, ...] = ("translation", "size")
"""The two terms of ``L_res`` (:class:`ResidualLoss`)."""


def cosine_loss(pred: Tensor, target: Tensor) -> Tensor:
    """``1 - cos`` between (B, 3) predicted and target vectors, per sample (B,)."""
    return 1.0 - F.cosine_similarity(pred, target, dim=-1, eps=1e-8)


def symmetric_rotation_loss(green: Tensor, red: Tensor, green_target: Tensor, red_target: Tensor,
                            red_weight: Tensor, symmetries: Tensor) -> Tensor:
    """Per sample the smallest decoupled rotation loss over the symmetry-equivalent targets.

    The target rotation R = [red, green, red x green] and each symmetry g give the targets (R g) e_y and
    (R g) e_x, the green and red vectors of the equivalent pose R g.

    Args:
        green, red: (B, 3) predicted vectors.
        green_target, red_target: (B, 3) the targets of R (unit, orthogonal).
        red_weight: (B,) lambda_r per sample.
        symmetries: (B, G, 3, 3) rotations g (the identity among them).

    Returns:
        (B,) ``min_g (1 - cos(green, R g e_y)) + lambda_r (1 - cos(red, R g e_x))``.
    """
    R = torch.stack([red_target, green_target, torch.linalg.cross(red_target, green_target)], dim=-1)
    Rg = R.unsqueeze(1) @ symmetries.to(R)  # (B, G, 3, 3)
    G = symmetries.shape[1]
    loss = (cosine_loss(green.unsqueeze(1).expand(-1, G, -1), Rg[..., 1])
            + red_weight.unsqueeze(1) * cosine_loss(red.unsqueeze(1).expand(-1, G, -1), Rg[..., 0]))
    return loss.amin(dim=1)


class ResidualLoss(nn.Module):
    """``L_res``: the MSE (m^2) of the predicted translation against T plus the MSE of the size residual.

    The translation term compares ``translation`` (centroid + residual) with ``T``, not the residual with the
    sample's ``t_residual`` (T minus the centroid of the ground-truth object points): on a predicted mask the
    network's residual is relative to that mask's centroid.

    Args:
        translation, size: the terms' weights (1 and 1: the paper's ``L_res``).
    """

    def __init__(self, translation: float = 1.0, size: float = 1.0) -> None:
        super().__init__()
        for name, value in (("translation", translation), ("size", size)):
            if value < 0:
                raise ValueError(f"residual loss weight {name} must be >= 0, got {value}")
        self.weights = {"translation": float(translation), "size": float(size)}

    def forward(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """The terms (:data:`RESIDUAL_TERMS`) and their weighted sum ``total`` (scalars).

        Args:
            outputs: ``translation``, ``size_residual`` (B, 3) metres.
            batch: ``T``, ``size_residual`` (B, 3) metres.
        """
        terms = {"translation": F.mse_loss(outputs["translation"], batch["T"]),
                 "size": F.mse_loss(outputs["size_residual"], batch["size_residual"])}
        terms["total"] = self.weights["translation"] * terms["translation"] + self.weights["size"] * terms["size"]
        return terms


class FSNetLoss(nn.Module):
    """Weighted sum of the four FS-Net loss terms.

    Args:
        seg, rec, rot, res: the weights (paper: 0.001, 1, 0.001, 1). ``rec = 0`` is the "no observed-point
            reconstruction" ablation (the term is still logged); ``res = 0`` trains the shape part alone (stage 1
            of the two-stage recipe: no other term reaches the residual PointNet).
        red_weight: lambda_r for objects that are not circularly symmetric.
    """

    def __init__(self, seg: float = 0.001, rec: float = 1.0, rot: float = 0.001, res: float = 1.0,
                 red_weight: float = 1.0) -> None:
        super().__init__()
        for name, value in (("seg", seg), ("rec", rec), ("rot", rot), ("res", res), ("red_weight", red_weight)):
            if value < 0:
                raise ValueError(f"loss weight {name} must be >= 0, got {value}")
        self.weights = {"seg": float(seg), "rec": float(rec), "rot": float(rot), "res": float(res)}
        self.red_weight = float(red_weight)
        self.residual = ResidualLoss()

    def forward(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Tensor],
                symmetries: Tensor | None = None) -> dict[str, Tensor]:
        """Loss terms and ``total`` (scalars).

        Args:
            outputs: of :class:`fsnet.models.components.fsnet_net.FSNet`: ``seg_logits (B,N,2)``,
                ``recon (B,N,3)``, ``green``/``red (B,3)`` or ``corners (B,8,3)``, ``translation``,
                ``size_residual (B,3)``.
            batch: ``labels (B,N)`` 0/1, ``recon_target (B,N,3)``, ``green``, ``red (B,3)``, ``symmetric (B,)``,
                ``R (B,3,3)``, ``size``, ``T``, ``size_residual (B,3)``.
            symmetries: optional (B, G, 3, 3) per sample its symmetry rotations, the identity among them
                (:meth:`fsnet.data.components.object_classes.ObjectClasses.symmetry_group`); None or G = 1: none.
        """
        labels = batch["labels"]
        seg = F.cross_entropy(outputs["seg_logits"].reshape(-1, 2), labels.reshape(-1))
        object_points = labels == 1
        rec = chamfer_distance(outputs["recon"], batch["recon_target"], x_weights=object_points,
                               y_weights=object_points).mean()
        if "corners" in outputs:
            rot = F.mse_loss(outputs["corners"], box_corner_targets(batch["R"], batch["size"]))
        else:
            red_weight = torch.where(batch["symmetric"], 0.0, self.red_weight).to(outputs["green"].dtype)
            if symmetries is None or symmetries.shape[1] == 1:
                rot = (cosine_loss(outputs["green"], batch["green"])
                       + red_weight * cosine_loss(outputs["red"], batch["red"])).mean()
            else:
                rot = symmetric_rotation_loss(outputs["green"], outputs["red"], batch["green"], batch["red"],
                                              red_weight, symmetries).mean()
        terms = {"seg": seg, "rec": rec, "rot": rot, "res": self.residual(outputs, batch)["total"]}
        terms["total"] = sum(self.weights[k] * terms[k] for k in LOSS_TERMS)
        return terms
