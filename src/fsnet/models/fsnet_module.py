"""``FSNetModule``: the LightningModule that trains and evaluates the FS-Net shape network (both parts jointly)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from fsnet.data.components.object_classes import ObjectClasses
from fsnet.geometry.icp import IcpRefinement
from fsnet.metrics.reconstruction import ReconstructionError
from fsnet.models.losses import LOSS_TERMS, FSNetLoss
from fsnet.models.pose_module import STAGES, PoseModule
from fsnet.models.prediction import check_green_weight, predict_pose


class FSNetModule(PoseModule):
    """Trains :class:`fsnet.models.components.fsnet_net.FSNet` on per-object batches of
    :class:`fsnet.data.nocs_datamodule.NocsDataModule` (or :class:`fsnet.data.linemod_datamodule.LinemodDataModule`);
    validates and tests as :class:`fsnet.models.pose_module.PoseModule` does, with the reconstruction error too.

    The weights can start from two part checkpoints (:meth:`load_part_checkpoints`, which ``fsnet-train`` calls
    for a run that does not resume): the shape part's (``net.encoder.*``, ``net.seg_head.*``,
    ``net.rotation_head.*``) from ``shape_ckpt``, a pose checkpoint, and the residual part's (``net.residual.*``)
    from ``residual_ckpt``, a :class:`fsnet.models.residual_module.ResidualModule` checkpoint.

    Args:
        net: the shape network.
        loss: the weighted loss.
        optimizer: partial optimizer (``params`` missing), e.g. Adam lr 1e-3.
        scheduler: partial LR scheduler (``optimizer`` missing) or None, e.g. StepLR(10, 0.5).
        rotation_method: ``svd`` or ``orthogonal``: rotation from the two vectors at inference.
        rotation_green_weight: green's confidence in that fit, red's ``1 - rotation_green_weight`` (0.5: alike,
            the reference); a test-time choice.
        icp_iterations: refine every evaluated pose by this many ICP steps against the object's model (0: FS-Net's
            poses as they are; instance-level data only, whose DataModule has ``model_surfaces``); with
            ``icp_keep_fraction``, ``icp_yaw_steps``, ``icp_yaw_step_deg``, ``icp_select_after``,
            ``icp_gate_start``, ``icp_gate_end``, ``icp_inlier_distance``
            (:class:`fsnet.geometry.icp.IcpRefinement`) and ``icp_model_points`` points per model surface;
            ``icp_symmetric`` False leaves the poses of the classes evaluated with ADD-S (any symmetry) as the
            network gives them. Test-time choices: no weight depends on them.
        heads_on_gt_mask: in training, the rotation and residual heads see the ground-truth object points
            (the predicted segmentation in evaluation).
        shape_ckpt: a pose checkpoint whose shape part starts this network, or None.
        residual_ckpt: a residual checkpoint whose residual part starts this network, or None.
    """

    PART_CHECKPOINTS: ClassVar[dict[str, str]] = {"shape": "shape_ckpt", "residual": "residual_ckpt"}
    """The network part (:data:`fsnet.models.components.fsnet_net.FSNet.PARTS`) -> the argument naming the
    checkpoint its weights come from."""
    CHECKPOINT_ARGUMENTS: ClassVar[dict[str, str]] = {"shape_ckpt": "pose", "residual_ckpt": "residual"}
    """The shape part comes from any pose checkpoint (an FSNetModule's), the residual part from a residual
    checkpoint (a ResidualModule's)."""

    def __init__(self, net: nn.Module, loss: FSNetLoss, optimizer: Callable, scheduler: Callable | None = None,
                 rotation_method: str = "svd", rotation_green_weight: float = 0.5, heads_on_gt_mask: bool = True,
                 shape_ckpt: str | None = None, residual_ckpt: str | None = None, icp_iterations: int = 0,
                 icp_keep_fraction: float = 1.0, icp_yaw_steps: int = 0, icp_yaw_step_deg: float = 30.0,
                 icp_select_after: int = 0, icp_gate_start: float = 0.0, icp_gate_end: float = 0.01,
                 icp_inlier_distance: float = 0.0, icp_symmetric: bool = True, icp_model_points: int = 2000) -> None:
        super().__init__(optimizer, scheduler)
        check_green_weight(rotation_green_weight)
        self.refinement = IcpRefinement(icp_iterations, icp_keep_fraction, icp_yaw_steps, icp_yaw_step_deg,
                                        icp_select_after, icp_gate_start, icp_gate_end,
                                        icp_inlier_distance)
        if icp_model_points < 1:
            raise ValueError(f"icp_model_points: expected a count >= 1, got {icp_model_points}")
        self.model_surfaces: torch.Tensor | None = None
        """(C, S, 3) metres: per class points on its model's surface, for the refinement (from the DataModule)."""
        # Plain values only: checkpoints must load with torch.load(weights_only=True).
        self.save_hyperparameters(logger=False, ignore=["net", "loss", "optimizer", "scheduler"])
        self.net = net
        self.loss = loss
        self.reconstruction = nn.ModuleDict({stage: ReconstructionError(ObjectClasses.nocs().names)
                                             for stage in STAGES})
        self.vis_batch: dict[str, Any] | None = None
        self.last_reconstruction: dict[str, dict[str, float | None]] = {}

    def setup(self, stage: str) -> None:
        super().setup(stage)
        if self.reconstruction["val"].class_names != self.classes.names:
            self.reconstruction = nn.ModuleDict({s: ReconstructionError(self.classes.names) for s in STAGES})
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if self.refinement.enabled and datamodule is not None:
            self.set_model_surfaces(getattr(datamodule, "model_surfaces", None),
                                    f"{type(datamodule).__name__} has none (only instance-level BOP data has); set "
                                    "model.icp_iterations=0")

    def set_model_surfaces(self, source: Callable[[int], Sequence[Any]] | None, missing: str = "") -> None:
        """Take the points of every class's model surface that the refinement fits from ``source(count)`` (per
        class a (count, 3) array, metres: a BOP DataModule's ``model_surfaces``, or
        :func:`fsnet.data.components.bop_splits.model_surfaces` of a folder).

        Raises:
            ValueError: ``source`` is None (category-level data has no models); the message ends with ``missing``.
        """
        if source is None:
            raise ValueError(f"icp_iterations={self.refinement.iterations}: refining poses needs every object's "
                             f"model; {missing}")
        surfaces = source(self.hparams.icp_model_points)
        self.model_surfaces = torch.stack([torch.as_tensor(np.asarray(s), dtype=torch.float32) for s in surfaces])

    def forward(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        mask = batch["labels"] == 1 if self.training and self.hparams.heads_on_gt_mask else None
        return self.net(batch["points"], batch["category"], object_mask=mask)

    # -------------------------------------------------------------------------------- part checkpoints
    def load_part_checkpoints(self, classes: ObjectClasses | None = None) -> list[str]:
        """Replace the weights of the parts whose checkpoint is given (``shape_ckpt``, ``residual_ckpt``) by the
        checkpoints' (self-describing, :func:`fsnet.inference.checkpoint.load_checkpoint`). Returns the parts
        loaded.

        Args:
            classes: the classes of the data this module will see; each checkpoint must have been trained on them.

        Raises:
            CheckpointError: a checkpoint is unusable, of the wrong kind (:data:`CHECKPOINT_ARGUMENTS`), of other
                classes, or its part's settings (:data:`fsnet.models.components.fsnet_net.FSNet.PART_SETTINGS`)
                differ from ``model.net``'s.
        """
        from fsnet.inference.checkpoint import CheckpointError, build_module, load_checkpoint

        loaded = []
        for part, argument in self.PART_CHECKPOINTS.items():
            path = self.hparams.get(argument)
            if not path:
                continue
            checkpoint = load_checkpoint(path, self.CHECKPOINT_ARGUMENTS[argument], role=f"model.{argument}")
            source = build_module(checkpoint)
            if classes is not None and tuple(source.classes.ids) != tuple(classes.ids):
                raise CheckpointError(f"{checkpoint.path}: trained on the classes {list(source.classes.names)}, the "
                                      f"data has {list(classes.names)}")
            keys = self.net.PART_SETTINGS[part]
            differ = [k for k in keys if source.net.settings.get(k) != self.net.settings.get(k)]
            if differ:
                detail = ", ".join(f"{k}: {source.net.settings.get(k)!r} there, {self.net.settings.get(k)!r} here"
                                   for k in differ)
                raise CheckpointError(f"{checkpoint.path}: its {part} part does not fit model.net ({detail}); give "
                                      f"model.net the settings it was trained with")
            for name in self.net.PARTS[part]:
                getattr(self.net, name).load_state_dict(getattr(source.net, name).state_dict())
            loaded.append(part)
        return loaded

    # -------------------------------------------------------------------------------------- training
    LOSS_NAMES: ClassVar[tuple[str, ...]] = LOSS_TERMS

    def loss_terms(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        return self.loss(outputs, batch, symmetries=self.symmetry_groups(batch["category"]))

    # ----------------------------------------------------------------------------------- evaluation
    def _eval_step(self, batch: Mapping[str, Any], batch_idx: int, stage: str) -> None:
        _, outputs = self._step(batch, stage)
        if outputs is None:
            return
        pose = self.evaluate(outputs, batch, stage)
        self._keep_for_pictures(batch, batch_idx, stage, outputs, pose)
        has_target = batch["has_target"]
        self.reconstruction[stage].update(outputs["recon"][has_target], batch["recon_target"][has_target],
                                          batch["labels"][has_target] == 1, batch["category"][has_target])

    def _keep_for_pictures(self, batch: Mapping[str, Any], batch_idx: int, stage: str,
                           outputs: Mapping[str, torch.Tensor], pose: Mapping[str, torch.Tensor]) -> None:
        if stage == "val" and batch_idx == 0:  # the picture callback draws as many of them as it is set to
            self.vis_batch = {
                "frame_index": batch["frame_index"].cpu(), "points": batch["points"].cpu(),
                "labels": batch["labels"].cpu(), "recon": outputs["recon"].detach().cpu(),
                "recon_target": batch["recon_target"].cpu(),
                "pred": {key: v.detach().cpu() for key, v in pose.items()},
                "gt": {"R": batch["R"].cpu(), "T": batch["T"].cpu(), "size": batch["size"].cpu()},
                "category": batch["category"].cpu(), "class_names": self.classes.names,
            }

    def _eval_epoch_end(self, stage: str) -> dict[str, Any]:
        reconstruction = self.reconstruction[stage].compute()
        self.reconstruction[stage].reset()
        if reconstruction["mean"] is not None:
            self.log(f"{stage}/reconstruction_cd_e3", reconstruction["mean"])
        self.last_reconstruction[stage] = reconstruction
        return super()._eval_epoch_end(stage)

    def metrics_document(self, stage: str = "test") -> dict[str, Any]:
        """:meth:`PoseModule.metrics_document` with ``"reconstruction"`` (per class, 10^-3 m^2)."""
        return {**super().metrics_document(stage), "reconstruction": self.last_reconstruction.get(stage, {})}

    # ----------------------------------------------------------------------------------- prediction
    def poses(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """``R (B, 3, 3)``, ``T (B, 3)`` metres and ``size (B, 3)`` metres from a batch's network outputs: the
        one rule that testing, ``predict_step`` and :class:`fsnet.inference.PoseEstimator` share."""
        pose = predict_pose(outputs, batch["category"], batch["mean_size"], self.hparams.rotation_method,
                            symmetric=self.circular(batch["category"]),
                            green_weight=self.hparams.rotation_green_weight)
        if self.refinement.enabled:
            if self.model_surfaces is None:
                raise ValueError(f"model.icp_iterations={self.refinement.iterations}: no model surfaces to refine "
                                 "against (set_model_surfaces; instance-level data only)")
            points = batch["points"]
            surfaces = self.model_surfaces.to(device=points.device, dtype=points.dtype)
            rows = torch.ones_like(batch["category"], dtype=torch.bool)
            if not self.hparams.icp_symmetric:
                symmetric = torch.tensor([c.symmetric for c in self.classes], device=points.device)
                rows = ~symmetric[batch["category"]]
            R, T = self.refinement(points[rows], outputs["head_mask"][rows], surfaces[batch["category"][rows]],
                                   pose["R"][rows].to(points.dtype), pose["T"][rows].to(points.dtype))
            pose["R"], pose["T"] = pose["R"].clone(), pose["T"].clone()
            pose["R"][rows], pose["T"][rows] = R.to(pose["R"].dtype), T.to(pose["T"].dtype)
        return pose
