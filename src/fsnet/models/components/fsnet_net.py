"""The FS-Net shape network: 3DGC encoder, segmentation + observed-point reconstruction, rotation
decoders and the residual PointNet, as one ``nn.Module``.

Data flow (defaults = paper widths)::

    points (B, N, 3) --3DGC encoder--> 5 layers (128, 128 @ N; 256, 256 @ N/4; 512 @ N/16), global (512)
    seg head:      [layers upsampled, global, one-hot] -> 512 -> 512 -> 2 logits + 3 recon coords per point
    selection:     M object points (ground-truth mask if given, else predicted): :func:`select_head_points`
    rotation head: [layers upsampled, one-hot] of the M points -> green/red vectors (or 8 box corners)
    residual net:  the M points minus the object centroid -> T - centroid, size - category mean size

Two parts (:data:`FSNet.PARTS`) that can be trained apart and loaded from separate checkpoints: the *shape* part
(encoder, seg/recon head, rotation head; :meth:`FSNet.shape_forward`, which also selects the head points) and the
*residual* part (the residual PointNet; :meth:`FSNet.residual_forward`), which sees nothing but the head points
(:class:`HeadPoints`) a mask selects. No gradient flows between them: the residual PointNet reads point
coordinates, and the mask that picks them is a comparison of logits. :meth:`FSNet.forward` runs both, the paper's
joint network; :class:`fsnet.models.components.residual_net.ResidualNet` is the residual part alone.

Every per-point head's first layer is evaluated per encoder resolution
(:meth:`fsnet.models.components.gcn3d.PointFeatures.project`), which is the same linear map as on the
concatenated 1286/1798-wide feature but skips the upsampled copies. ``experiments/bench_shape_net.py``
holds the straightforward formulation and the tests check that both give the same outputs and gradients.
"""

from __future__ import annotations

import copy
import math
from typing import Any, ClassVar, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.constants import NUM_CATEGORIES
from fsnet.models.components.batchnorm_folding import (
    fold_batchnorms_,
    is_folded,
    linear_params,
    normalize_unfolded,
)
from fsnet.models.components.gcn3d import GCN3DEncoder, PointFeatures
from fsnet.models.components.pointnet import PointMLP, PointNetEncoder, ResidualPointNet
from fsnet.models.components.rotation_heads import RotationHead
from fsnet.ops import gather_points

ENCODERS = ("3dgc", "pointnet")


def select_head_points(
    mask: Tensor, num_points: int, random: bool, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor]:
    """A fixed number of object points per batch element, so the heads stay batched.

    The object points are put in an order (input order when ``random`` is False, a random permutation
    from ``generator`` when True) and ``num_points`` positions are taken evenly spread over them
    (``pos = j * count // num_points``): with at least ``num_points`` object points that is a subset
    without repetition (a uniformly random one when ``random``), with fewer every point is used
    ``floor`` or ``ceil(num_points / count)`` times. A row without any object point falls back to all points.

    Args:
        mask: (B, N) bool, True for object points.
        num_points: M.
        random: draw the order at random (training) or keep the input order (eval, deterministic).
        generator: random source when ``random`` (global RNG when None).

    Returns:
        ``(index, mask)``: (B, M) long indices into N, and the (B, N) bool mask actually used.
    """
    if mask.dim() != 2 or mask.dtype != torch.bool:
        raise ValueError(
            f"select_head_points: expected a (B, N) bool mask, got {tuple(mask.shape)} {mask.dtype}"
        )
    if num_points < 1:
        raise ValueError(f"select_head_points: expected num_points >= 1, got {num_points}")
    b, n = mask.shape
    mask = mask | ~mask.any(dim=1, keepdim=True)
    if random:
        key = torch.rand(b, n, generator=generator, device=mask.device)
    else:
        key = torch.zeros(b, n, device=mask.device)
    order = key.masked_fill(~mask, 2.0).argsort(dim=1, stable=True)  # object points first
    count = mask.sum(dim=1, keepdim=True)
    pos = torch.arange(num_points, device=mask.device).unsqueeze(0) * count // num_points
    return order.gather(1, pos), mask


def check_seg_threshold(threshold: float) -> float:
    """``threshold`` as a float when it is a probability strictly between 0 and 1, else ValueError."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"segmentation threshold: expected a probability in (0, 1), got {threshold}")
    return float(threshold)


def predicted_object_mask(seg_logits: Tensor, threshold: float = 0.5) -> Tensor:
    """(B, N) bool: the points the segmentation ``seg_logits`` (B, N, 2) calls object: object probability (the
    softmax of the two logits) above ``threshold``. At 0.5 that is object logit > background logit, exactly."""
    margin = math.log(check_seg_threshold(threshold) / (1.0 - threshold))  # softmax p > t  <=>  l1 - l0 > logit(t)
    return seg_logits[..., 1] - seg_logits[..., 0] > margin


class HeadPoints(NamedTuple):
    """The object points the rotation head and the residual PointNet work on (:func:`head_points`)."""

    index: Tensor
    """(B, M) long indices into the N input points."""
    mask: Tensor
    """(B, N) bool, the mask they were selected from (all points in a row that had none)."""
    centroid: Tensor
    """(B, 3) metres, the mean of the mask's points."""
    centred: Tensor
    """(B, M, 3) metres, the selected points minus the centroid."""


def head_points(points: Tensor, mask: Tensor, num_points: int, random: bool,
                generator: torch.Generator | None = None) -> HeadPoints:
    """The ``num_points`` points of ``mask`` the heads see (:func:`select_head_points`) and their mask's centroid.

    Args:
        points: (B, N, 3) metres.
        mask: (B, N) bool object points (ground truth or predicted).
        num_points: M.
        random: random order (training) or the input order (evaluation, deterministic).
        generator: random source when ``random`` (global RNG when None).
    """
    index, used = select_head_points(mask, num_points, random, generator)
    w = used.to(points.dtype).unsqueeze(-1)
    centroid = (points * w).sum(dim=1) / w.sum(dim=1)
    return HeadPoints(index, used, centroid, gather_points(points, index) - centroid.unsqueeze(1))


def residual_outputs(residual: ResidualPointNet, head: HeadPoints, one_hot: Tensor) -> dict[str, Tensor]:
    """The residual PointNet on the head points, centred by their mask's centroid.

    Args:
        residual: the network.
        head: the head points.
        one_hot: (B, num_categories) class one-hot.

    Returns:
        ``t_residual`` (B, 3) T - centroid; ``size_residual`` (B, 3) size - class mean size; ``centroid`` (B, 3);
        ``translation`` (B, 3) centroid + t_residual; metres.
    """
    t_res, s_res = residual(head.centred, one_hot)
    return {"t_residual": t_res, "size_residual": s_res, "centroid": head.centroid,
            "translation": head.centroid + t_res}


class SegReconHead(nn.Module):
    """Per-point MLP giving 2 segmentation logits and 3 reconstructed coordinates per point.

    Input per point: ``[encoder layers (upsampled), global feature, category one-hot]``.

    Args:
        point_dim: width of the concatenated encoder layers.
        global_dim: width of the global feature.
        num_categories: length of the one-hot.
        widths: hidden channels (paper: 512, 512), each with BatchNorm + ReLU.
        output_unit: metres per unit of the reconstructed coordinates (see ``FSNet``).
    """

    linear_bn_pairs = (("first", "first_norm"),)

    def __init__(
        self, point_dim: int, global_dim: int, num_categories: int, widths=(512, 512), output_unit: float = 1.0
    ):
        super().__init__()
        widths = tuple(int(w) for w in widths)
        self.point_dim, self.output_unit = point_dim, float(output_unit)
        self.first = nn.Linear(point_dim + global_dim + num_categories, widths[0])
        self.first_norm = nn.BatchNorm1d(widths[0])
        self.rest = PointMLP(widths[0], widths[1:]) if len(widths) > 1 else None
        self.out = nn.Linear(widths[-1], 5)

    def _from_first(self, h: Tensor, activated: bool = False) -> tuple[Tensor, Tensor]:
        """Everything after the first linear map; ``activated``: h is already ReLU(BN(.))."""
        b, n, _ = h.shape
        if not activated:
            h = F.relu(normalize_unfolded(self.first_norm, h.reshape(b * n, -1)), inplace=True).view(b, n, -1)
        if self.rest is not None:
            h = self.rest(h)
        out = self.out(h)
        return out[..., :2], out[..., 2:] * self.output_unit

    def forward(self, features: PointFeatures, one_hot: Tensor) -> tuple[Tensor, Tensor]:
        """Fast path. Args: features of all points; one_hot (B, num_categories).

        Returns:
            ``(seg_logits (B, N, 2), recon (B, N, 3))``.
        """
        w, b = linear_params(self.first, self.first_norm)
        per_object = torch.cat([features.global_feature, one_hot.to(w.dtype)], dim=1)
        bias = torch.addmm(b, per_object, w[:, self.point_dim :].t())
        # With the BatchNorm in the weights, the ReLU goes with the projection (fused there at inference).
        folded = is_folded(self.first_norm)
        h = features.project(w[:, : self.point_dim], biases=bias, relu=folded)
        return self._from_first(h, activated=folded)

    def forward_dense(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Straightforward path on x: (B, N, point_dim + global_dim + num_categories)."""
        return self._from_first(F.linear(x, *linear_params(self.first, self.first_norm)))


class FSNet(nn.Module):
    """FS-Net shape network (segmentation, observed-point reconstruction, rotation, residuals).

    Two parts (:data:`PARTS`): ``shape`` (:meth:`shape_forward`) and ``residual`` (:meth:`residual_forward`);
    :meth:`forward` runs both, the paper's joint network. ``settings`` holds the constructor's arguments.

    Args:
        num_categories: number of object categories (one-hot length).
        encoder: ``3dgc`` (paper) or ``pointnet`` (G2L ablation: coordinates through a shared MLP).
        rotation_head: ``decoupled`` (paper: green + red vectors) or ``g2l`` (8 box corners + Kabsch).
        encoder_widths: the 5 encoder layer widths.
        supports: 3DGC support directions per kernel.
        neighbors: 3DGC k (after pooling ``min(k, N_l // 8)``).
        pool_rate: 3DGC pooling rate.
        pool_neighbors: 3DGC pooling max over this many nearest neighbours.
        train_pool_sampling: pooling choice in training mode (``random`` default, ``fps``, ``stride``).
        eval_pool_sampling: pooling choice in eval mode (``stride`` default, ``fps``); deterministic.
        final_bn_relu: BatchNorm + ReLU after the last graph conv.
        seg_widths: hidden widths of the segmentation/reconstruction MLP.
        rot_widths: per-point widths of each rotation decoder.
        rot_fc_width: FC width of each rotation decoder.
        rot_dropout: dropout of the rotation decoders.
        res_widths: shared-MLP widths of the residual PointNet.
        res_fc_widths: FC widths of the residual PointNet.
        res_dropout: dropout of the residual PointNet.
        num_head_points: M, points selected as object for the rotation head and the residual net.
        metric_output_unit: metres per unit of the outputs that are lengths (reconstructed points, translation
            and size residuals): the last linear layers then work with O(1) weights although the targets are
            centimetres (0.1, the default: decimetres; 1.0: metres). Same function class, better conditioned
            for Adam: on the demo schedule it cut the median translation error from 3.7 to 2.2 cm and the size
            error from 17 % to 12 % (test split, ``experiments/pose_error_breakdown.py``).
        rot_coords: also give the rotation decoders the selected points' centred, RMS-normalised
            coordinates (not in the paper; see :class:`RotationHead`).
        seg_threshold: object probability above which a point counts as object when the heads' points come
            from the predicted segmentation (0.5: the more likely label). A test-time choice: it changes no
            weight, so part checkpoints do not compare it.
        chunk_elems: working-set size of the 3DGC neighbour max (speed only; None: tuned default).
        kernel_backend: how the 3DGC neighbour max, kNN and nearest upsampling run (speed only): ``auto``
            (the compiled CPU kernels where they build, else torch ops), ``native``, ``torch``; see
            :data:`fsnet.ops.backend.KERNEL_BACKENDS`.
    """

    PARTS: ClassVar[dict[str, tuple[str, ...]]] = {
        "shape": ("encoder", "seg_head", "rotation_head"),
        "residual": ("residual",),
    }
    """The parts and the submodules (attribute names, so state-dict prefixes) that hold each; every parameter and
    buffer belongs to exactly one part, so the weights of two part checkpoints make one network."""
    PART_SETTINGS: ClassVar[dict[str, tuple[str, ...]]] = {
        "shape": ("num_categories", "encoder", "rotation_head", "encoder_widths", "supports", "neighbors",
                  "pool_rate", "pool_neighbors", "eval_pool_sampling", "final_bn_relu", "seg_widths", "rot_widths",
                  "rot_fc_width", "num_head_points", "metric_output_unit", "rot_coords"),
        "residual": ("num_categories", "res_widths", "res_fc_widths", "metric_output_unit"),
    }
    """The constructor arguments a part's evaluation outputs depend on besides its weights: the weights of a part
    fit another network whose settings of that part are the same (training-only settings such as dropout and the
    speed settings may differ). The residual part's M is the shape part's (it sees the shape part's head points)."""

    def __init__(
        self,
        num_categories: int = NUM_CATEGORIES,
        encoder: str = "3dgc",
        rotation_head: str = "decoupled",
        encoder_widths: tuple[int, ...] | list[int] = (128, 128, 256, 256, 512),
        supports: int = 7,
        neighbors: int = 10,
        pool_rate: int = 4,
        pool_neighbors: int = 4,
        train_pool_sampling: str = "random",
        eval_pool_sampling: str = "stride",
        final_bn_relu: bool = True,
        seg_widths: tuple[int, ...] | list[int] = (512, 512),
        rot_widths: tuple[int, int] | list[int] = (1024, 256),
        rot_fc_width: int = 256,
        rot_dropout: float = 0.2,
        res_widths: tuple[int, ...] | list[int] = (128, 256, 512),
        res_fc_widths: tuple[int, ...] | list[int] = (256, 128),
        res_dropout: float = 0.2,
        num_head_points: int = 1000,
        metric_output_unit: float = 0.1,
        rot_coords: bool = False,
        seg_threshold: float = 0.5,
        chunk_elems: int | None = None,
        kernel_backend: str = "auto",
    ):
        super().__init__()
        self.settings: dict[str, Any] = plain_settings({
            "num_categories": num_categories, "encoder": encoder, "rotation_head": rotation_head,
            "encoder_widths": encoder_widths, "supports": supports, "neighbors": neighbors, "pool_rate": pool_rate,
            "pool_neighbors": pool_neighbors, "train_pool_sampling": train_pool_sampling,
            "eval_pool_sampling": eval_pool_sampling, "final_bn_relu": final_bn_relu, "seg_widths": seg_widths,
            "rot_widths": rot_widths, "rot_fc_width": rot_fc_width, "rot_dropout": rot_dropout,
            "res_widths": res_widths, "res_fc_widths": res_fc_widths, "res_dropout": res_dropout,
            "num_head_points": num_head_points, "metric_output_unit": metric_output_unit, "rot_coords": rot_coords,
            "seg_threshold": seg_threshold, "chunk_elems": chunk_elems, "kernel_backend": kernel_backend,
        })
        """The constructor's arguments (lists as tuples), what a part checkpoint is compared with."""
        if encoder not in ENCODERS:
            raise ValueError(f"encoder: expected one of {ENCODERS}, got {encoder!r}")
        if num_categories < 1 or num_head_points < 1:
            raise ValueError(
                f"FSNet: bad num_categories={num_categories} or num_head_points={num_head_points}"
            )
        self.num_categories, self.num_head_points = num_categories, num_head_points
        self.seg_threshold = check_seg_threshold(seg_threshold)
        self.inference_only = False  # True on fused_for_inference() copies
        self.encoder_kind, self.rotation_kind = encoder, rotation_head
        if encoder == "3dgc":
            self.encoder = GCN3DEncoder(
                encoder_widths, supports, neighbors, pool_rate, pool_neighbors,
                train_pool_sampling, eval_pool_sampling, final_bn_relu, chunk_elems, kernel_backend,
            )  # fmt: skip
        else:
            self.encoder = PointNetEncoder(encoder_widths)
        point_dim, global_dim = self.encoder.channels, int(encoder_widths[-1])
        if metric_output_unit <= 0:
            raise ValueError(f"FSNet: metric_output_unit must be > 0, got {metric_output_unit}")
        self.seg_head = SegReconHead(point_dim, global_dim, num_categories, seg_widths, metric_output_unit)
        self.rotation_head = RotationHead(
            point_dim, num_categories, rotation_head, rot_widths, rot_fc_width, rot_dropout, rot_coords
        )
        self.residual = ResidualPointNet(
            num_categories, res_widths, res_fc_widths, res_dropout, metric_output_unit
        )

    def fused_for_inference(self) -> FSNet:
        """A copy for deployment: every head BatchNorm folded into its linear map once (eval-mode
        statistics), so no forward pays the per-call fold (a pass over every head weight matrix, about 4.4 M
        values at paper widths, as many as the heads' activations at batch 1). Same outputs as ``self.eval()``
        up to float rounding; a snapshot of the current weights, not for training (its forward refuses
        training mode)."""
        fused = fold_batchnorms_(copy.deepcopy(self).eval())
        fused.inference_only = True
        return fused

    def check_inputs(self, points: Tensor, category: Tensor, object_mask: Tensor | None) -> None:
        """Raise ValueError unless the inputs have the shapes and values :meth:`forward` expects."""
        if points.dim() != 3 or points.shape[-1] != 3 or not points.is_floating_point():
            raise ValueError(f"points: expected float (B, N, 3), got {tuple(points.shape)} {points.dtype}")
        b, n, _ = points.shape
        if n < self.encoder.min_points():
            raise ValueError(f"points: expected at least {self.encoder.min_points()} points, got {n}")
        if not torch.isfinite(points).all():
            raise ValueError("points: expected finite coordinates, got NaN or inf")
        if category.shape != (b,) or category.dtype not in (torch.int32, torch.int64):
            raise ValueError(
                f"category: expected integer (B,) = ({b},), got {tuple(category.shape)} {category.dtype}"
            )
        if b and (category.min() < 0 or category.max() >= self.num_categories):
            raise ValueError(
                f"category: expected values in 0..{self.num_categories - 1}, got {category.tolist()}"
            )
        if object_mask is not None and (object_mask.shape != (b, n) or object_mask.dtype != torch.bool):
            raise ValueError(
                f"object_mask: expected bool (B, N) = ({b}, {n}), "
                f"got {tuple(object_mask.shape)} {object_mask.dtype}"
            )

    def one_hot(self, category: Tensor, dtype: torch.dtype) -> Tensor:
        """(B, num_categories) one-hot of the (B,) class indices."""
        return F.one_hot(category.long(), self.num_categories).to(dtype)

    def shape_forward(
        self,
        points: Tensor,
        category: Tensor,
        object_mask: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[dict[str, Tensor], HeadPoints]:
        """The shape part: encoder, segmentation and reconstruction, head points, rotation head.

        Args: as :meth:`forward`.

        Returns:
            ``(outputs, head points)``: the outputs are :meth:`forward`'s without the residual part's
            (``t_residual``, ``size_residual``, ``centroid``, ``translation``); the head points come from
            ``object_mask`` when given, else from the predicted segmentation.
        """
        if self.training and self.inference_only:
            raise RuntimeError("FSNet.fused_for_inference() copies are for inference: call .eval() on them")
        self.check_inputs(points, category, object_mask)
        one_hot = self.one_hot(category, points.dtype)
        feats = self.encoder(points, generator)
        seg_logits, recon = self.seg_head(feats, one_hot)
        mask = object_mask if object_mask is not None else predicted_object_mask(seg_logits, self.seg_threshold)
        head = head_points(points, mask, self.num_head_points, self.training, generator)
        out = {"seg_logits": seg_logits, "recon": recon}
        out.update(self.rotation_head(feats, one_hot, head.index, head.centred))
        out.update(head_index=head.index, head_mask=head.mask, global_feature=feats.global_feature)
        return out, head

    def residual_forward(self, head: HeadPoints, category: Tensor) -> dict[str, Tensor]:
        """The residual part on the head points (the second output of :meth:`shape_forward`); outputs as
        :func:`residual_outputs`. ``category``: (B,) long class indices."""
        return residual_outputs(self.residual, head, self.one_hot(category, head.centred.dtype))

    def forward(
        self,
        points: Tensor,
        category: Tensor,
        object_mask: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """Run the network (both parts).

        Args:
            points: (B, N, 3) metres, camera frame (the crop, object and background).
            category: (B,) long, category index 0..num_categories-1 (class id - 1).
            object_mask: optional (B, N) bool ground-truth object points; when given (training) the rotation
                head and the residual net use it, else the predicted segmentation.
            generator: random source of the training-mode choices (pooling, point selection); the global
                RNG when None. Eval mode draws nothing.

        Returns:
            dict with
            ``seg_logits`` (B, N, 2) background/object logits;
            ``recon`` (B, N, 3) reconstructed observed points minus T, camera orientation, metres;
            ``green``, ``red`` (B, 3) unnormalised predicted object y and x axes in the camera frame;
            ``corners`` (B, 8, 3), ``rotation`` (B, 3, 3): g2l head only;
            ``t_residual`` (B, 3) T - centroid; ``size_residual`` (B, 3) size - category mean size, metres;
            ``centroid`` (B, 3) mean of the object points the heads used (``head_mask``);
            ``translation`` (B, 3) centroid + t_residual;
            ``head_index`` (B, M) the selected points; ``head_mask`` (B, N) the mask they came from;
            ``global_feature`` (B, C).
        """
        out, head = self.shape_forward(points, category, object_mask, generator)
        out.update(self.residual_forward(head, category))
        return out


def plain_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """Constructor arguments with every list or tuple as a tuple of plain values (configs give lists, defaults
    tuples), so that two networks' settings compare equal when they build the same network."""
    return {k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in settings.items()}


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
