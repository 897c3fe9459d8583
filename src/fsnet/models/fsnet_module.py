"""``FSNetModule``: the LightningModule that trains and evaluates the FS-Net shape network."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Mapping
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from fsnet.data.components.object_classes import ObjectClasses
from fsnet.geometry.boxes import make_rt
from fsnet.metrics.add_accuracy import MEAN, format_add_table
from fsnet.metrics.nocs_map import HEADLINE_KEYS, ROW_NAMES, NocsPoseMAP, format_tables, headline
from fsnet.metrics.reconstruction import ReconstructionError
from fsnet.models.add_evaluation import AddEvaluation
from fsnet.models.losses import LOSS_TERMS, FSNetLoss
from fsnet.models.prediction import predict_pose

EVAL_IOU_MODES: tuple[str, ...] = ("nocs_legacy", "exact")
"""Every evaluation reports the published (legacy) IoU and the exact one."""
EVALUATIONS: tuple[str, ...] = ("nocs_map", "add")
"""What a DataModule's ``evaluation`` may ask for: the NOCS mAP (category level) or ADD(-S) (instance level)."""


class FSNetModule(L.LightningModule):
    """Trains :class:`fsnet.models.components.fsnet_net.FSNet` on per-object batches of
    :class:`fsnet.data.nocs_datamodule.NocsDataModule` (or :class:`fsnet.data.linemod_datamodule.LinemodDataModule`);
    validates and tests with the metric the DataModule's ``evaluation`` names: the NOCS metric per frame
    (``nocs_map``) or ADD(-S) over every target (``add``). The classes (names, ids, symmetries) are the
    DataModule's ``classes`` (:class:`ObjectClasses`; the NOCS categories without a DataModule).

    Args:
        net: the shape network.
        loss: the weighted loss.
        optimizer: partial optimizer (``params`` missing), e.g. Adam lr 1e-3.
        scheduler: partial LR scheduler (``optimizer`` missing) or None, e.g. StepLR(10, 0.5).
        rotation_method: ``svd`` or ``orthogonal``: rotation from the two vectors at inference.
        heads_on_gt_mask: in training, the rotation and residual heads see the ground-truth object points
            (the predicted segmentation in evaluation).
    """

    def __init__(self, net: nn.Module, loss: FSNetLoss, optimizer: Callable, scheduler: Callable | None = None,
                 rotation_method: str = "svd", heads_on_gt_mask: bool = True) -> None:
        super().__init__()
        # Plain values only: checkpoints must load with torch.load(weights_only=True).
        self.save_hyperparameters(logger=False, ignore=["net", "loss", "optimizer", "scheduler"])
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.net = net
        self.loss = loss
        self.metrics = nn.ModuleDict({
            # Frames are gathered to every rank before the update (a frame's objects may be spread over
            # ranks by the sampler), so the metric itself must not sync again.
            stage: nn.ModuleDict({mode: NocsPoseMAP(iou_mode=mode, sync_on_compute=False)
                                  for mode in EVAL_IOU_MODES})
            for stage in ("val", "test")
        })
        self.reconstruction = nn.ModuleDict({stage: ReconstructionError(ObjectClasses.nocs().names)
                                             for stage in ("val", "test")})
        self._frames: dict[str, dict[int, dict[str, Any]]] = {"val": {}, "test": {}}
        self.dropped = {"train": 0, "val": 0, "test": 0}
        self.vis_batch: dict[str, Any] | None = None
        self.last_results: dict[str, dict[str, dict[str, float]]] = {}
        self.last_metric_results: dict[str, dict[str, dict[str, torch.Tensor]]] = {}
        """``{stage: {iou mode: NocsPoseMAP.compute()}}`` of the last evaluation (for metrics.json)."""
        self.last_reconstruction: dict[str, dict[str, float | None]] = {}
        self.last_num_frames: dict[str, int] = {}
        self.classes = ObjectClasses.nocs()
        self.evaluation = "nocs_map"
        self.test_boxes = "gt"
        """Where the test's 2D boxes come from (the DataModule's ``test_boxes``): ``gt`` or ``detections``."""
        self.add_evaluation: nn.ModuleDict | None = None

    def setup(self, stage: str) -> None:
        """Take the classes and the evaluation from the DataModule (checked against the network)."""
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if datamodule is None:
            return
        self.classes = getattr(datamodule, "classes", None) or ObjectClasses.nocs()
        if getattr(self.net, "num_categories", len(self.classes)) != len(self.classes):
            raise ValueError(f"the network's one-hot has {self.net.num_categories} classes, the data "
                             f"{len(self.classes)} ({list(self.classes.names)}): set model.net.num_categories "
                             "(fsnet-train sets it from the data)")
        self.evaluation = getattr(datamodule, "evaluation", "nocs_map")
        self.test_boxes = getattr(datamodule, "test_boxes", "gt")
        if self.evaluation not in EVALUATIONS:
            raise ValueError(f"evaluation: expected one of {EVALUATIONS}, got {self.evaluation!r}")
        if self.evaluation == "add" and self.add_evaluation is None:
            models = datamodule.evaluation_models()
            self.add_evaluation = nn.ModuleDict({stage: AddEvaluation(**models) for stage in ("val", "test")})
        if self.reconstruction["val"].class_names != self.classes.names:
            self.reconstruction = nn.ModuleDict({s: ReconstructionError(self.classes.names) for s in ("val", "test")})

    def symmetry_groups(self, category: torch.Tensor) -> torch.Tensor | None:
        """(B, G, 3, 3) symmetry rotations of the batch's classes for the loss; None when no class has any."""
        if self.classes.group_size == 1:
            return None
        groups = torch.stack([self.classes.symmetry_group(c) for c in range(len(self.classes))])
        return groups.to(category.device)[category]

    def circular(self, category: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the samples whose class is circular about y at test time (NOCS mugs count as not)."""
        return torch.tensor(self.classes.circular_table(handle_visible=True), device=category.device)[category]

    def forward(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        mask = batch["labels"] == 1 if self.training and self.hparams.heads_on_gt_mask else None
        return self.net(batch["points"], batch["category"], object_mask=mask)

    # -------------------------------------------------------------------------------------- training
    def _step(self, batch: Mapping[str, Any], stage: str) -> tuple[torch.Tensor | None, dict | None]:
        self.dropped[stage] += int(batch.get("dropped", 0))
        n = len(batch["category"])
        if n == 0:  # every sample of the batch had too few object points
            return None, None
        outputs = self(batch)
        terms = self.loss(outputs, batch, symmetries=self.symmetry_groups(batch["category"]))
        for name in (*LOSS_TERMS, "total"):
            self.log(f"{stage}/loss_{name}", terms[name], batch_size=n, on_step=stage == "train",
                     on_epoch=True, prog_bar=name == "total", sync_dist=stage != "train")
        return terms["total"], outputs

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor | None:
        loss, _ = self._step(batch, "train")
        return loss

    def on_train_epoch_end(self) -> None:
        self._log_dropped("train")

    def _log_dropped(self, stage: str) -> None:
        self.log(f"{stage}/dropped_samples", float(self.dropped[stage]), reduce_fx="sum", sync_dist=True)
        self.dropped[stage] = 0

    # ----------------------------------------------------------------------------------- evaluation
    def _eval_step(self, batch: Mapping[str, Any], batch_idx: int, stage: str) -> None:
        _, outputs = self._step(batch, stage)
        if outputs is None:
            return
        pose = self.poses(outputs, batch)
        self._keep_for_pictures(batch, batch_idx, stage, outputs, pose)
        has_target = batch["has_target"]
        self.reconstruction[stage].update(outputs["recon"][has_target], batch["recon_target"][has_target],
                                          batch["labels"][has_target] == 1, batch["category"][has_target])
        if self.evaluation == "add":
            self.add_evaluation[stage].add(batch, pose["R"], pose["T"])
            return
        rt = make_rt(pose["R"], pose["T"]).cpu().numpy()
        size = pose["size"].cpu().numpy()
        frames = self._frames[stage]
        for i, f in enumerate(batch["frame_index"].tolist()):
            entry = frames.setdefault(f, {"gt": batch["frame_gt"][i], "pred": defaultdict(list)})
            entry["pred"]["RTs"].append(rt[i])
            entry["pred"]["scales"].append(size[i])
            entry["pred"]["class_ids"].append(self.classes.ids[int(batch["category"][i])])
            entry["pred"]["scores"].append(float(batch["score"][i]))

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

    def _eval_epoch_end(self, stage: str) -> dict[str, dict[str, dict[str, float]]]:
        self._log_dropped(stage)
        self._reconstruction_epoch_end(stage)
        if self.evaluation == "add":
            return self._add_epoch_end(stage)
        frames = self._with_all_frames(self._gather_frames(self._frames[stage]), stage)
        empty = {"RTs": np.zeros((0, 4, 4)), "scales": np.zeros((0, 3)), "class_ids": np.zeros(0, np.int64),
                 "scores": np.zeros(0)}
        preds = [{k: np.asarray(v) for k, v in e["pred"].items()} or empty for e in frames.values()]
        targets = [e["gt"] for e in frames.values()]
        results, raw = {}, {}
        for mode, metric in self.metrics[stage].items():
            if preds:
                metric.update(preds, targets)
            if not metric.pred_count:
                continue
            raw[mode] = metric.compute()
            table = headline(raw[mode])
            metric.reset()
            results[mode] = table
            for key in HEADLINE_KEYS:
                for name in ROW_NAMES:
                    value = table[key][name]
                    if value == value:  # NaN (no ground truth of a class) is not logged
                        self.log(f"{stage}/{mode}/{key}/{name}", value)  # every rank holds the gathered result
        if "exact" in results:
            # One scalar to select checkpoints by: exact IoU50 and 10deg10cm, averaged over the classes present.
            present = [results["exact"][k][n] for k in ("IoU50", "10deg10cm") for n in ROW_NAMES[:-1]
                       if results["exact"][k][n] == results["exact"][k][n]]
            self.log(f"{stage}/score", float(np.mean(present)) if present else 0.0)
        self.last_num_frames[stage] = len(frames)  # before the clear: frames may be the same dict
        self._frames[stage].clear()
        self.last_results[stage] = results
        self.last_metric_results[stage] = raw
        return results

    def _reconstruction_epoch_end(self, stage: str) -> None:
        reconstruction = self.reconstruction[stage].compute()
        self.reconstruction[stage].reset()
        if reconstruction["mean"] is not None:
            self.log(f"{stage}/reconstruction_cd_e3", reconstruction["mean"])
        self.last_reconstruction[stage] = reconstruction

    def _add_epoch_end(self, stage: str) -> dict:
        """ADD(-S) over every target of the stage's dataset (missing ones fail); logs per class and the mean."""
        dataset = getattr(getattr(self.trainer, "datamodule", None), f"{stage}_set", None)
        evaluation = self.add_evaluation[stage]
        if dataset is None or self.trainer.sanity_checking:
            evaluation.reset()
            return {}
        doc = evaluation.finish(dataset.targets())
        for key in ("add_s", "add_s_auc"):
            for name, value in doc[key].items():
                if value is not None:
                    self.log(f"{stage}/{key}/{name}", value)  # every rank holds the merged result
        # The scalar checkpoints are selected by: mean ADD(-S) accuracy over the objects.
        self.log(f"{stage}/score", doc["add_s"][MEAN] if doc["add_s"][MEAN] is not None else 0.0)
        self.last_results[stage] = doc
        return doc

    def format_results(self, stage: str) -> str:
        """The stage's last headline tables (one per IoU mode, AP in percent), for the console."""
        results = self.last_results.get(stage)
        if not results:
            return f"(no {stage} results)"
        boxes = "ground-truth" if stage != "test" or self.test_boxes == "gt" else "detector"
        if self.evaluation == "add":
            return f"{stage} split, {boxes} boxes, ADD(-S) (percent)\n{format_add_table(results)}"
        return format_tables(results, stage, boxes)

    def _with_all_frames(self, frames: dict[int, dict[str, Any]], stage: str) -> dict[int, dict[str, Any]]:
        """Add the frames none of whose objects produced a sample: their ground truth still counts."""
        dataset = getattr(getattr(self.trainer, "datamodule", None), f"{stage}_set", None)
        if dataset is None or self.trainer.sanity_checking:
            return frames
        for f in range(len(dataset.frames)):
            if f not in frames:
                frames[f] = {"gt": dataset.frame_targets(f), "pred": {}}
        return frames

    @staticmethod
    def _gather_frames(frames: dict[int, dict[str, Any]]) -> dict[int, dict[str, Any]]:
        """Merge the per-frame predictions of all ranks (identity in a single process)."""
        if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
            return frames
        gathered: list[dict | None] = [None] * dist.get_world_size()
        dist.all_gather_object(gathered, {f: {"gt": e["gt"], "pred": dict(e["pred"])} for f, e in frames.items()})
        merged: dict[int, dict[str, Any]] = {}
        for part in gathered:
            for f, e in sorted(part.items()):
                entry = merged.setdefault(f, {"gt": e["gt"], "pred": defaultdict(list)})
                for key, values in e["pred"].items():
                    entry["pred"][key].extend(values)
        return dict(sorted(merged.items()))

    def validation_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "val")

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")

    def test_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "test")

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")

    # ----------------------------------------------------------------------------------- prediction
    def poses(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """``R (B, 3, 3)``, ``T (B, 3)`` metres and ``size (B, 3)`` metres from a batch's network outputs: the
        one rule that testing, ``predict_step`` and :class:`fsnet.inference.PoseEstimator` share."""
        return predict_pose(outputs, batch["category"], batch["mean_size"], self.hparams.rotation_method,
                            symmetric=self.circular(batch["category"]))

    def predict_step(self, batch: Mapping[str, Any], batch_idx: int) -> dict[str, Any]:
        """``trainer.predict``: the poses of a batch's objects.

        Returns:
            ``frame`` list[str], ``frame_index (B,)``, ``class_id (B,)`` (NOCS 1..6, BOP obj_id), ``score (B,)``,
            ``box (B, 4)`` ``[y1, x1, y2, x2]`` pixels, ``R (B, 3, 3)``, ``T (B, 3)`` m, ``size (B, 3)`` m,
            ``RT (B, 4, 4)`` ``[R | T]``.
        """
        class_ids = torch.as_tensor(self.classes.ids, device=batch["category"].device)[batch["category"]]
        out = {"frame": list(batch["frame"]), "frame_index": batch["frame_index"], "class_id": class_ids,
               "score": batch["score"], "box": batch["box"]}
        if len(batch["category"]) == 0:
            return {**out, "R": batch["R"], "T": batch["T"], "size": batch["size"],
                    "RT": make_rt(batch["R"], batch["T"])}
        pose = self.poses(self(batch), batch)
        return {**out, **pose, "RT": make_rt(pose["R"], pose["T"])}

    # ----------------------------------------------------------------------------------- optimiser
    def configure_optimizers(self) -> dict[str, Any]:
        optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return {"optimizer": optimizer}
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": self.scheduler_factory(optimizer=optimizer), "interval": "epoch"}}

