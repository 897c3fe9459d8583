"""Rotation heads of FS-Net: the decoupled green/red vector decoders and the G2L-style box-corner head.

Each decoder is, as in the reference: per-point 1x1 convs (default 1024, 256) with BatchNorm + ReLU, max over
points, FC 256 with BatchNorm + ReLU, dropout 0.2, linear output. The heads see a per-point feature
``[encoder layers (upsampled), category one-hot]`` of the points selected as object.

Speed. The first layer is where the cost is (1286 -> 1024 per point and decoder). It is evaluated with
:meth:`fsnet.models.components.gcn3d.PointFeatures.project` (each encoder level's block of columns on that
level's few points, gathered afterwards; the one-hot block becomes a per-object bias); the decoders of a
head share the gathers and concatenations of that computation.
:meth:`RotationHead.forward_dense` is the straightforward formulation on a dense feature (same weights).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.geometry.boxes import box_corners
from fsnet.geometry.icp import rigid_fit
from fsnet.models.components.batchnorm_folding import (
    is_folded,
    linear_bn,
    linear_bn_max,
    linear_params,
    normalize_unfolded,
)
from fsnet.models.components.gcn3d import PointFeatures

ROTATION_HEADS = ("decoupled", "g2l")


def box_corner_targets(rotation: Tensor, size: Tensor) -> Tensor:
    """Targets of the G2L head: object-centred box corners in the camera orientation.

    Args:
        rotation: (B, 3, 3) object-to-camera rotation.
        size: (B, 3) box extents along the canonical x, y, z (metres, or normalised: the Kabsch fit of
            :func:`rotation_from_box_corners` does not depend on the extents).

    Returns:
        (B, 8, 3) ``R @ corner_k``, corners in NOCS order (:func:`fsnet.geometry.boxes.box_corners`).
    """
    if rotation.dim() != 3 or rotation.shape[1:] != (3, 3) or size.shape != (rotation.shape[0], 3):
        raise ValueError(
            f"box_corner_targets: expected (B, 3, 3) and (B, 3), "
            f"got {tuple(rotation.shape)}, {tuple(size.shape)}"
        )
    return box_corners(size) @ rotation.transpose(1, 2)


def rotation_from_box_corners(corners: Tensor) -> Tensor:
    """Rotation that best maps the canonical unit box onto predicted corners (Kabsch, det-corrected SVD).

    The box extents do not bias the fit: with ``p_k = R diag(s) a_k`` (``a_k`` the unit-box corners) the
    cross-covariance is ``R diag(s) sum_k a_k a_k^T = 2 R diag(s)``, whose orthogonal polar factor is ``R``.

    Args:
        corners: (B, 8, 3) corners in NOCS order (:func:`box_corner_targets`), any common offset.

    Returns:
        (B, 3, 3) rotation matrices (det +1).
    """
    if corners.dim() != 3 or corners.shape[1:] != (8, 3):
        raise ValueError(f"rotation_from_box_corners: expected (B, 8, 3), got {tuple(corners.shape)}")
    unit = box_corners(torch.ones(3, dtype=corners.dtype, device=corners.device)).expand_as(corners)
    return rigid_fit(unit, corners, torch.ones_like(corners[..., 0]))[0]


class VectorDecoder(nn.Module):
    """One decoder: per-point 1x1 convs (BatchNorm + ReLU), max over points, FC (BatchNorm + ReLU),
    dropout, linear output.

    Args:
        in_dim: per-point input channels.
        out_dim: output size.
        widths: per-point channels (paper: 1024, 256).
        fc_width: FC channels (paper: 256).
        dropout: dropout probability before the output (paper: 0.2).
    """

    linear_bn_pairs = (("first", "first_norm"), ("second", "second_norm"), ("fc", "fc_norm"))

    def __init__(
        self, in_dim: int, out_dim: int, widths=(1024, 256), fc_width: int = 256, dropout: float = 0.2
    ):
        super().__init__()
        if len(widths) != 2:
            raise ValueError(f"VectorDecoder: expected 2 per-point widths, got {widths}")
        self.first = nn.Linear(in_dim, widths[0])
        self.first_norm = nn.BatchNorm1d(widths[0])
        self.second = nn.Linear(widths[0], widths[1])
        self.second_norm = nn.BatchNorm1d(widths[1])
        self.fc = nn.Linear(widths[1], fc_width)
        self.fc_norm = nn.BatchNorm1d(fc_width)
        self.dropout = nn.Dropout(dropout)
        self.out = nn.Linear(fc_width, out_dim)

    def first_params(self) -> tuple[Tensor, Tensor]:
        """(weight, bias) of the first 1x1 conv, its BatchNorm folded in eval mode."""
        return linear_params(self.first, self.first_norm)

    def from_first(self, h: Tensor, activated: bool = False) -> Tensor:
        """Everything after the first linear map.

        Args:
            h: (B, M, widths[0]), ``x W^T + b`` with ``(W, b) = first_params()``.
            activated: h is already the first layer's output after its BatchNorm and ReLU.

        Returns:
            (B, out_dim).
        """
        b, m, _ = h.shape
        h = h.reshape(b * m, -1)
        if not activated:
            h = F.relu(normalize_unfolded(self.first_norm, h), inplace=True)
        # max over points first, ReLU after: the same (ReLU is monotonic) on B rows instead of B * M
        h = F.relu(linear_bn_max(h, self.second, self.second_norm, m))
        h = F.relu(linear_bn(h, self.fc, self.fc_norm), inplace=True)
        return self.out(self.dropout(h))

    def forward(self, x: Tensor) -> Tensor:
        """Args: x (B, M, in_dim) per-point features. Returns (B, out_dim)."""
        return self.from_first(F.linear(x, *self.first_params()))


class RotationHead(nn.Module):
    """The vector decoders on the selected object points (decoupled: green + red; g2l: 8 corners).

    Args:
        point_dim: width of the encoder's concatenated per-point feature.
        num_categories: length of the one-hot appended to it.
        kind: ``decoupled`` (outputs ``green``, ``red``: (B, 3) each, unnormalised) or ``g2l`` (outputs
            ``corners`` (B, 8, 3), object-centred camera-orientation box corners, plus the Kabsch
            ``rotation`` and its ``green``/``red`` columns, detached: the G2L loss is on the corners, and
            SVD gradients are unstable for boxes with two equal sides).
        widths: per-point 1x1 conv channels of each decoder (paper: 1024, 256).
        fc_width: FC channels after the max (paper: 256).
        dropout: dropout before the output layer (paper: 0.2).
        coords: also feed each selected point's coordinates (centred on the object points' centroid,
            divided by their RMS radius: shift and scale invariant like the encoder) to the decoders' first
            layer. Not in the paper: the 3DGC features are local and the max over points discards where a
            feature is, which an axis pointing at a part (a mug's handle, x) needs. Default off.
    """

    def __init__(
        self,
        point_dim: int,
        num_categories: int,
        kind: str = "decoupled",
        widths: tuple[int, int] | list[int] = (1024, 256),
        fc_width: int = 256,
        dropout: float = 0.2,
        coords: bool = False,
    ):
        super().__init__()
        if kind not in ROTATION_HEADS:
            raise ValueError(f"rotation head: expected one of {ROTATION_HEADS}, got {kind!r}")
        self.kind, self.point_dim, self.num_categories = kind, point_dim, num_categories
        self.coords = bool(coords)
        in_dim = point_dim + num_categories + (3 if self.coords else 0)
        names = ("green", "red") if kind == "decoupled" else ("corners",)
        self.decoders = nn.ModuleDict(
            {
                n: VectorDecoder(in_dim, 3 if kind == "decoupled" else 24, widths, fc_width, dropout)
                for n in names
            }
        )

    def _outputs(self, raw: dict[str, Tensor]) -> dict[str, Tensor]:
        if self.kind == "decoupled":
            return raw
        corners = raw["corners"].view(-1, 8, 3)
        rot = rotation_from_box_corners(corners.detach())
        return {"corners": corners, "rotation": rot, "green": rot[:, :, 1], "red": rot[:, :, 0]}

    @staticmethod
    def normalized_coords(centred: Tensor) -> Tensor:
        """(B, M, 3) centred coordinates divided by their RMS radius per object (the ``coords`` input)."""
        rms = centred.square().sum(-1).mean(-1).sqrt().clamp_min(1e-6)
        return centred / rms.view(-1, 1, 1)

    def forward(
        self, features: PointFeatures, one_hot: Tensor, index: Tensor, centred: Tensor | None = None
    ) -> dict[str, Tensor]:
        """Fast path: the decoders' first layers via :meth:`PointFeatures.project` (shared gathers).

        Args:
            features: encoder output for all input points.
            one_hot: (B, num_categories) category one-hot.
            index: (B, M) indices of the selected object points.
            centred: (B, M, 3) those points minus the object centroid (metres); needed with ``coords``.

        Returns:
            dict, see the class docstring.
        """
        if features.channels != self.point_dim:
            raise ValueError(
                f"RotationHead: expected {self.point_dim} feature channels, got {features.channels}"
            )
        if self.coords and (centred is None or centred.shape != (*index.shape, 3)):
            raise ValueError(f"RotationHead(coords=True): expected centred points {(*index.shape, 3)}")
        pd, nc, decs = self.point_dim, self.num_categories, list(self.decoders.values())
        oh = one_hot.to(decs[0].first.weight.dtype)
        params = [d.first_params() for d in decs]
        weights = [w[:, :pd] for w, _ in params]
        biases = [torch.addmm(b, oh, w[:, pd : pd + nc].t()) for w, b in params]
        extra = None
        if self.coords:  # the coordinates' columns: one more per-point term of the projection
            xyz = self.normalized_coords(centred)
            extra = [[(xyz, w[:, pd + nc :])] for w, _ in params]
        # With the BatchNorms in the weights the ReLU goes with the projection (fused there at inference).
        activated = all(is_folded(d.first_norm) for d in decs)
        hs = features.project(weights, index, biases, relu=activated, extra=extra)
        return self._outputs(
            {n: d.from_first(h, activated) for (n, d), h in zip(self.decoders.items(), hs, strict=True)}
        )

    def forward_dense(self, x: Tensor, centred: Tensor | None = None) -> dict[str, Tensor]:
        """Straightforward path on a dense per-point feature x: (B, M, point_dim + num_categories), plus
        ``centred`` (B, M, 3) with ``coords``."""
        if self.coords:
            x = torch.cat([x, self.normalized_coords(centred)], dim=-1)
        return self._outputs({n: d(x) for n, d in self.decoders.items()})
