"""``PoseModule``: what FS-Net's two LightningModules share, the validation, test and prediction of poses.

:class:`fsnet.models.fsnet_module.FSNetModule` (the joint network) and :class:`fsnet.models.residual_module.
ResidualModule` (the residual part alone) both predict, per object sample, a translation and a size; the first
always a rotation too, the second when a shape network gives it one. Every evaluation scores the translation and
size per class (:class:`fsnet.metrics.residual_error.ResidualError`); with rotations also the metric the
DataModule's ``evaluation`` names: the NOCS metric per frame (``nocs_map``) or ADD(-S) over every target (``add``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import lightning as L
import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from fsnet.data.components.object_classes import ObjectClasses
from fsnet.geometry.boxes import make_rt
from fsnet.metrics.add_accuracy import MEAN, format_add_table
from fsnet.metrics.metrics_document import metrics_document
from fsnet.metrics.nocs_map import HEADLINE_KEYS, ROW_NAMES, NocsPoseMAP, format_tables, headline
from fsnet.metrics.residual_error import ResidualError
from fsnet.models.add_evaluation import AddEvaluation
from fsnet.models.prediction import predict_size

EVAL_IOU_MODES: tuple[str, ...] = ("nocs_legacy", "exact")
"""Every evaluation reports the published (legacy) IoU and the exact one."""
EVALUATIONS: tuple[str, ...] = ("nocs_map", "add")
"""What a DataModule's ``evaluation`` may ask for: the NOCS mAP (category level) or ADD(-S) (instance level)."""
STAGES: tuple[str, ...] = ("val", "test")


class PoseModule(L.LightningModule):
    """The evaluation half of a pose LightningModule. The classes (names, ids, symmetries) are the DataModule's
    ``classes`` (:class:`ObjectClasses`; the NOCS categories without a DataModule, or a checkpoint's).

    Subclasses hold the network as ``net`` (with ``num_categories``), implement ``forward(batch)``,
    :meth:`loss_terms` (naming its terms in :attr:`LOSS_NAMES`), ``poses`` and ``_eval_step`` (which calls
    :meth:`_step` and :meth:`evaluate`), and say with :attr:`has_rotation` whether they predict rotations.

    Args:
        optimizer: partial optimizer (``params`` missing), e.g. Adam lr 1e-3.
        scheduler: partial LR scheduler (``optimizer`` missing) or None, e.g. StepLR(10, 0.5).
    """

    CHECKPOINT_ARGUMENTS: ClassVar[dict[str, str]] = {}
    """The constructor arguments that name checkpoints -> the kind each must be (:mod:`fsnet.inference.checkpoint`);
    ``fsnet-train`` checks them before anything is built."""

    LOSS_NAMES: ClassVar[tuple[str, ...]] = ()
    """The weighted terms :meth:`loss_terms` returns besides ``total`` (each logged as ``<stage>/loss_<name>``)."""

    def __init__(self, optimizer: Callable, scheduler: Callable | None = None) -> None:
        super().__init__()
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.metrics = nn.ModuleDict({
            # Frames are gathered to every rank before the update (a frame's objects may be spread over
            # ranks by the sampler), so the metric itself must not sync again.
            stage: nn.ModuleDict({mode: NocsPoseMAP(iou_mode=mode, sync_on_compute=False)
                                  for mode in EVAL_IOU_MODES})
            for stage in STAGES
        })
        self.residual_error = nn.ModuleDict({stage: ResidualError(ObjectClasses.nocs().names) for stage in STAGES})
        self._frames: dict[str, dict[int, dict[str, Any]]] = {"val": {}, "test": {}}
        self.dropped = {"train": 0, "val": 0, "test": 0}
        self.last_results: dict[str, dict[str, dict[str, float]]] = {}
        self.last_metric_results: dict[str, dict[str, dict[str, torch.Tensor]]] = {}
        """``{stage: {iou mode: NocsPoseMAP.compute()}}`` of the last evaluation (for metrics.json)."""
        self.last_residual_error: dict[str, dict[str, dict[str, float | None]]] = {}
        """``{stage: ResidualError.compute()}`` of the last evaluation."""
        self.last_num_frames: dict[str, int] = {}
        self.classes = ObjectClasses.nocs()
        self.evaluation = "nocs_map"
        self.test_boxes = "gt"
        """Where the test's 2D boxes come from (the DataModule's ``test_boxes``): ``gt`` or ``detections``."""
        self.add_evaluation: nn.ModuleDict | None = None

    @property
    def has_rotation(self) -> bool:
        """Whether :meth:`poses` gives rotations (so the NOCS metric or ADD(-S) can be computed)."""
        return True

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
        if self.evaluation == "add" and self.add_evaluation is None and self.has_rotation:
            models = datamodule.evaluation_models()
            self.add_evaluation = nn.ModuleDict({stage: AddEvaluation(**models) for stage in STAGES})
        if self.residual_error["val"].class_names != self.classes.names:
            self.residual_error = nn.ModuleDict({s: ResidualError(self.classes.names) for s in STAGES})

    def symmetry_groups(self, category: torch.Tensor) -> torch.Tensor | None:
        """(B, G, 3, 3) symmetry rotations of the batch's classes for the loss; None when no class has any."""
        if self.classes.group_size == 1:
            return None
        groups = torch.stack([self.classes.symmetry_group(c) for c in range(len(self.classes))])
        return groups.to(category.device)[category]

    def circular(self, category: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the samples whose class is circular about y at test time (NOCS mugs count as not)."""
        return torch.tensor(self.classes.circular_table(handle_visible=True), device=category.device)[category]

    def poses(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """``R (B, 3, 3)``, ``T (B, 3)`` metres and ``size (B, 3)`` metres from a batch's network outputs."""
        raise NotImplementedError

    def loss_terms(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The loss of a batch: ``total`` and the terms of :attr:`LOSS_NAMES` (scalars)."""
        raise NotImplementedError

    # -------------------------------------------------------------------------------------- training
    def _step(self, batch: Mapping[str, Any], stage: str) -> tuple[torch.Tensor | None, dict | None]:
        """Forward and loss of a batch, logged; ``(None, None)`` for a batch left empty by dropped samples."""
        self.dropped[stage] += int(batch.get("dropped", 0))
        n = len(batch["category"])
        if n == 0:  # every sample of the batch had too few object points
            return None, None
        outputs = self(batch)
        terms = self.loss_terms(outputs, batch)
        for name in (*self.LOSS_NAMES, "total"):
            self.log(f"{stage}/loss_{name}", terms[name], batch_size=n, on_step=stage == "train",
                     on_epoch=True, prog_bar=name == "total", sync_dist=stage != "train")
        return terms["total"], outputs

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor | None:
        loss, _ = self._step(batch, "train")
        return loss

    def _log_dropped(self, stage: str) -> None:
        self.log(f"{stage}/dropped_samples", float(self.dropped[stage]), reduce_fx="sum", sync_dist=True)
        self.dropped[stage] = 0

    def on_train_epoch_end(self) -> None:
        self._log_dropped("train")

    # ----------------------------------------------------------------------------------- evaluation
    def evaluate(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any],
                 stage: str) -> dict[str, torch.Tensor] | None:
        """Score a validation or test batch: the translation and size errors (objects with targets) and, with
        rotations, the batch's poses for the epoch's NOCS metric or ADD(-S). Returns the poses (None without
        rotations)."""
        has_target = batch["has_target"]
        # With rotations the errors are the final pose's (a refinement may move the translation).
        pose = self.poses(outputs, batch) if self.has_rotation else None
        translation = outputs["translation"] if pose is None else pose["T"]
        size = predict_size(outputs["size_residual"], batch["mean_size"]) if pose is None else pose["size"]
        self.residual_error[stage].update(translation[has_target], batch["T"][has_target],
                                          size[has_target], batch["size"][has_target], batch["category"][has_target])
        if pose is None:
            return None
        if self.evaluation == "add":
            self.add_evaluation[stage].add(batch, pose["R"], pose["T"])
            return pose
        rt = make_rt(pose["R"], pose["T"]).cpu().numpy()
        pose_size = pose["size"].cpu().numpy()
        frames = self._frames[stage]
        for i, f in enumerate(batch["frame_index"].tolist()):
            entry = frames.setdefault(f, {"gt": batch["frame_gt"][i], "pred": defaultdict(list)})
            entry["pred"]["RTs"].append(rt[i])
            entry["pred"]["scales"].append(pose_size[i])
            entry["pred"]["class_ids"].append(self.classes.ids[int(batch["category"][i])])
            entry["pred"]["scores"].append(float(batch["score"][i]))
        return pose

    def _eval_step(self, batch: Mapping[str, Any], batch_idx: int, stage: str) -> None:
        raise NotImplementedError

    def _eval_epoch_end(self, stage: str) -> dict[str, Any]:
        self._log_dropped(stage)
        self._residual_error_epoch_end(stage)
        if not self.has_rotation:
            self.last_results[stage] = {}
            return {}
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

    def _residual_error_epoch_end(self, stage: str) -> None:
        """Log ``{stage}/translation_error_cm/{class}``, ``{stage}/size_error_cm/{class}`` and their ``mean``."""
        errors = self.residual_error[stage].compute()
        self.residual_error[stage].reset()
        for quantity, row in errors.items():
            for name, value in row.items():
                if value is not None:
                    self.log(f"{stage}/{quantity}/{name}", value)
        self.last_residual_error[stage] = errors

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

    def metrics_document(self, stage: str = "test") -> dict[str, Any]:
        """The stage's results as ``metrics.json`` holds them (:mod:`fsnet.reporting.run_metrics`): with rotations
        the NOCS metric document (or ADD(-S)'s on instance-level data), and ``"residual_error"``
        (:class:`ResidualError`: translation and size error per class, cm)."""
        if not self.has_rotation:
            doc: dict[str, Any] = {}
        elif self.evaluation == "add":
            doc = dict(self.last_results.get(stage, {}))
        else:
            doc = metrics_document(self.last_metric_results.get(stage, {}), self.last_num_frames.get(stage, 0))
        doc["residual_error"] = self.last_residual_error.get(stage, {})
        return doc

    def format_results(self, stage: str) -> str:
        """The stage's last tables for the console: the pose metric (one table per IoU mode, AP in percent; or
        ADD(-S)) and the translation and size errors."""
        lines = []
        results = self.last_results.get(stage)
        boxes = "ground-truth" if stage != "test" or self.test_boxes == "gt" else "detector"
        if results and self.evaluation == "add":
            lines.append(f"{stage} split, {boxes} boxes, ADD(-S) (percent)\n{format_add_table(results)}")
        elif results:
            lines.append(format_tables(results, stage, boxes))
        errors = self.last_residual_error.get(stage)
        if errors:
            for quantity, row in errors.items():
                values = ", ".join(f"{name} {value:.2f}" for name, value in row.items() if value is not None)
                lines.append(f"{stage} {quantity} (mean over objects per class): {values or 'no objects'}")
        return "\n".join(lines) if lines else f"(no {stage} results)"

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
    def predict_step(self, batch: Mapping[str, Any], batch_idx: int) -> dict[str, Any]:
        """``trainer.predict``: the poses of a batch's objects.

        Returns:
            ``frame`` list[str], ``frame_index (B,)``, ``class_id (B,)`` (NOCS 1..6, BOP obj_id), ``score (B,)``,
            ``box (B, 4)`` ``[y1, x1, y2, x2]`` pixels, ``R (B, 3, 3)``, ``T (B, 3)`` m, ``size (B, 3)`` m,
            ``RT (B, 4, 4)`` ``[R | T]``.
        """
        if not self.has_rotation:
            raise ValueError(f"{type(self).__name__} without a rotation source predicts no poses")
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

