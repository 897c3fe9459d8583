"""``ResidualModule``: the LightningModule that trains FS-Net's residual part (translation and size) alone."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import torch

from fsnet.models.components.fsnet_net import predicted_object_mask
from fsnet.models.components.residual_net import ResidualNet
from fsnet.models.losses import RESIDUAL_TERMS, ResidualLoss
from fsnet.models.pose_module import PoseModule
from fsnet.models.prediction import check_green_weight, predict_pose

POINTS_SOURCES: tuple[str, ...] = ("auto", "gt", "shape")
"""Where the residual net's object points come from: ``gt`` the ground-truth mask (an oracle at test time),
``shape`` the predicted segmentation of the frozen shape network of ``shape_ckpt``, ``auto`` the latter when a
shape checkpoint is given, else the former."""


class FrozenShapeNetwork:
    """The shape network of a pose checkpoint, held outside the module's parameters and state dict (its weights
    are the checkpoint's, not the residual run's): eval mode, no gradients.

    Args:
        module: the pose checkpoint's :class:`fsnet.models.fsnet_module.FSNetModule`.
    """

    def __init__(self, module: Any) -> None:
        self.module = module.eval().requires_grad_(False)

    @property
    def classes(self):
        return self.module.classes

    @torch.no_grad()
    def __call__(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The shape part's outputs (``seg_logits``, ``green``/``red`` or ``rotation``, ...) on ``batch["points"]``."""
        net = self.module.net
        points = batch["points"]
        if next(net.parameters()).device != points.device:
            self.module.to(points.device)
        outputs, _ = net.shape_forward(points, batch["category"])
        return outputs


class ResidualModule(PoseModule):
    """Trains :class:`fsnet.models.components.residual_net.ResidualNet` alone on the per-object batches of the
    pose DataModules (NOCS layout or BOP), with its own loss (:class:`fsnet.models.losses.ResidualLoss`), optimiser
    and schedule; its checkpoints are of kind ``residual`` and combine with a shape checkpoint into an
    :class:`fsnet.models.fsnet_module.FSNetModule` (``model.shape_ckpt=... model.residual_ckpt=...``).

    The object points come from the ground-truth mask or from the predicted segmentation of a frozen shape
    network (``shape_ckpt``, any pose checkpoint; loaded in :meth:`setup`, never trained, not saved with the
    module). Validation and test log the translation and size error per class (cm,
    :class:`fsnet.metrics.residual_error.ResidualError`); with a shape checkpoint, which gives the rotation, also
    the NOCS metric (or ADD(-S)) of the poses its rotation and this module's translation and size make.

    Args:
        net: the residual network.
        loss: the residual loss.
        optimizer: partial optimizer (``params`` missing).
        scheduler: partial LR scheduler (``optimizer`` missing) or None.
        shape_ckpt: a pose checkpoint: the masks (``points_source`` ``shape``/``auto``) and the rotations.
        points_source: one of :data:`POINTS_SOURCES`.
        rotation_method: ``svd`` or ``orthogonal``: the shape network's rotation from its two vectors.
        rotation_green_weight: green's confidence in that fit, red's ``1 - rotation_green_weight`` (0.5: alike,
            the reference); a test-time choice.
    """

    CHECKPOINT_ARGUMENTS: ClassVar[dict[str, str]] = {"shape_ckpt": "pose"}

    def __init__(self, net: ResidualNet, loss: ResidualLoss, optimizer: Callable, scheduler: Callable | None = None,
                 shape_ckpt: str | None = None, points_source: str = "auto", rotation_method: str = "svd",
                 rotation_green_weight: float = 0.5) -> None:
        super().__init__(optimizer, scheduler)
        check_green_weight(rotation_green_weight)
        if points_source not in POINTS_SOURCES:
            raise ValueError(f"points_source: expected one of {POINTS_SOURCES}, got {points_source!r}")
        if points_source == "shape" and not shape_ckpt:
            raise ValueError("points_source=shape takes the masks of a shape network: give model.shape_ckpt=PATH")
        self.save_hyperparameters(logger=False, ignore=["net", "loss", "optimizer", "scheduler"])
        self.net = net
        self.loss = loss
        self.shape_network: FrozenShapeNetwork | None = None
        """The frozen shape network of ``shape_ckpt`` once :meth:`setup` (or :meth:`load_shape_network`) ran."""

    @property
    def points_source(self) -> str:
        """``gt`` or ``shape`` (``auto`` resolved)."""
        source = self.hparams.points_source
        if source == "auto":
            return "shape" if self.hparams.shape_ckpt else "gt"
        return source

    @property
    def has_rotation(self) -> bool:
        return bool(self.hparams.shape_ckpt)

    def load_shape_network(self) -> FrozenShapeNetwork:
        """Load ``shape_ckpt`` (once) as the frozen shape network.

        Raises:
            CheckpointError: the file is unusable or not a pose checkpoint.
        """
        from fsnet.inference.checkpoint import build_module, load_checkpoint

        if self.shape_network is None:
            self.shape_network = FrozenShapeNetwork(build_module(load_checkpoint(self.hparams.shape_ckpt, "pose",
                                                                                 role="model.shape_ckpt")))
        return self.shape_network

    def setup(self, stage: str) -> None:
        super().setup(stage)
        if not self.hparams.shape_ckpt:
            return
        from fsnet.inference.checkpoint import CheckpointError

        shape = self.load_shape_network()
        if tuple(shape.classes.ids) != tuple(self.classes.ids):
            raise CheckpointError(f"{self.hparams.shape_ckpt}: the shape network was trained on the classes "
                                  f"{list(shape.classes.names)}, the data has {list(self.classes.names)}")
        # The combined network feeds the residual part the shape part's head points: train on the same count.
        if shape.module.net.num_head_points != self.net.num_head_points:
            raise CheckpointError(f"{self.hparams.shape_ckpt}: the shape network selects "
                                  f"{shape.module.net.num_head_points} head points, the residual network "
                                  f"{self.net.num_head_points} (set model.net.num_head_points to match)")

    def forward(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The residual outputs (``translation``, ``size_residual``, ...) and, with a shape network, its
        outputs (rotation vectors, ``seg_logits``) for ``batch`` (``points``, ``category``; ``labels`` for the
        ground-truth mask)."""
        shape = None
        if self.hparams.shape_ckpt and (self.points_source == "shape" or not self.training):
            shape = self.load_shape_network()(batch)
        if self.points_source == "shape":
            mask = predicted_object_mask(shape["seg_logits"], self.shape_network.module.net.seg_threshold)
        else:
            mask = batch["labels"] == 1
        outputs = self.net(batch["points"], batch["category"], mask)
        return outputs if shape is None else {**shape, **outputs}

    # -------------------------------------------------------------------------------------- training
    LOSS_NAMES: ClassVar[tuple[str, ...]] = RESIDUAL_TERMS

    def loss_terms(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        return self.loss(outputs, batch)

    def _eval_step(self, batch: Mapping[str, Any], batch_idx: int, stage: str) -> None:
        _, outputs = self._step(batch, stage)
        if outputs is not None:
            self.evaluate(outputs, batch, stage)

    # ----------------------------------------------------------------------------------- prediction
    def poses(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The shape network's rotation with this module's translation and size (the rule of
        :meth:`fsnet.models.fsnet_module.FSNetModule.poses`)."""
        if not self.has_rotation:
            raise ValueError("ResidualModule: poses need a rotation source: give model.shape_ckpt=PATH")
        return predict_pose(outputs, batch["category"], batch["mean_size"], self.hparams.rotation_method,
                            symmetric=self.circular(batch["category"]),
                            green_weight=self.hparams.rotation_green_weight)
