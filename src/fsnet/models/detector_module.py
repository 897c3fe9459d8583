"""``DetectorModule``: the LightningModule that trains and evaluates the YOLOv3 2D detector on whole frames.

Batches come from :class:`fsnet.data.nocs_frame_datamodule.NocsFrameDataModule`. Validation and test report
COCO box mAP (:class:`fsnet.metrics.detection_map.DetectionMAP`: mAP@0.5 and mAP@0.5:0.95, per class) in the
original image's pixels; the test also writes the detections of every test frame as a detections JSON
(:mod:`fsnet.formats.detections`), the input of the pose network's evaluation on detector boxes
(``data.test_boxes=detections data.detections=<that file>``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from fsnet.data.components.letterbox import boxes_to_original_torch
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.points import NOCS_CLASSES
from fsnet.formats.detections import Detection, detections_from_prediction, save_detections
from fsnet.metrics.detection_map import DetectionMAP, format_table
from fsnet.models.components.anchors import anchor_fitness, kmeans_anchors
from fsnet.models.components.darknet_weights import load_darknet_weights
from fsnet.models.components.yolo_loss import YoloLoss
from fsnet.models.components.yolo_postprocess import postprocess

LOSS_TERMS: tuple[str, ...] = ("box", "obj", "cls")


class DetectorModule(L.LightningModule):
    """Trains :class:`fsnet.models.components.yolo.YOLOv3` on letterboxed frames.

    Args:
        net: the detector network.
        loss: the YOLO loss.
        optimizer: partial optimizer (``params`` missing).
        scheduler: partial LR scheduler (``optimizer`` missing) or None; stepped every optimisation step.
            A ``total_steps=None`` keyword (e.g. :func:`fsnet.models.lr_schedules.warmup_cosine`) is filled
            with the trainer's estimated steps.
        darknet_weights: a Darknet ``.weights`` file loaded at the start of fitting (mismatched output
            layers skipped), e.g. COCO's ``yolov3.weights``.
        anchors_from_data: at the start of fitting, k-means anchors from the training boxes replace the
            network's (a resumed checkpoint restores its own afterwards).
        init_biases: prior-probability initialisation of the output biases at the start of fitting.
        conf_threshold, iou_threshold, max_detections, pre_nms_topk: post-processing
            (:func:`fsnet.models.components.yolo_postprocess.postprocess`).
        detections_file: where the test writes its detections JSON (None: ``detections_test.json`` in the
            trainer's ``default_root_dir``).
        detections_min_score: detections below this score stay out of that file (the mAP sees them all;
            the pose network would otherwise run on every low-score box).
    """

    def __init__(self, net: nn.Module, loss: YoloLoss, optimizer: Callable, scheduler: Callable | None = None,
                 darknet_weights: str | None = None, anchors_from_data: bool = False, init_biases: bool = True,
                 conf_threshold: float = 0.001, iou_threshold: float = 0.6, max_detections: int = 100,
                 pre_nms_topk: int = 3000, detections_file: str | None = None,
                 detections_min_score: float = 0.1) -> None:
        super().__init__()
        self.save_hyperparameters(logger=False, ignore=["net", "loss", "optimizer", "scheduler"])
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.net = net
        self.loss = loss
        self.metrics = nn.ModuleDict({stage: DetectionMAP(num_classes=net.num_classes)
                                      for stage in ("val", "test")})
        self._detections: list[Detection] = []
        self.vis_batch: dict[str, Any] | None = None
        self.last_results: dict[str, dict[str, Any]] = {}
        self.classes: ObjectClasses = NOCS_CLASSES
        """The data's classes: the DataModule's (``setup``) or the checkpoint's (:mod:`fsnet.inference`)."""

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        return self.net(images)

    # ---------------------------------------------------------------------------------------- setup
    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        self.classes = getattr(datamodule, "classes", None) or self.classes
        if stage != "fit":
            return
        if self.hparams.darknet_weights:
            report = load_darknet_weights(self.net, self.hparams.darknet_weights)
            print(f"DetectorModule: {self.hparams.darknet_weights}: loaded {report.loaded} layers, kept the "
                  f"initialisation of {len(report.skipped)} (file classes: {report.file_classes})", file=sys.stderr)
        elif self.hparams.init_biases and datamodule is not None:
            self.net.init_output_biases(datamodule.image_size)
        if self.hparams.anchors_from_data:
            if datamodule is None:
                raise ValueError("anchors_from_data needs a datamodule with a train_set")
            datamodule.setup("fit")
            wh = torch.as_tensor(datamodule.train_set.all_boxes_wh(), dtype=torch.float32)
            n_scales, per_scale = self.net.anchors.shape[:2]
            anchors = kmeans_anchors(wh, n_scales * per_scale, seed=0)
            self.net.set_anchors(anchors.reshape(n_scales, per_scale, 2))
            print(f"DetectorModule: k-means anchors from {len(wh)} training boxes (mean best IoU "
                  f"{anchor_fitness(wh, anchors):.3f}): {anchors.round().int().tolist()}", file=sys.stderr)
        if not self.net.has_anchors:
            raise ValueError("the detector has no anchors: give model.net.anchors or set model.anchors_from_data")

    # ------------------------------------------------------------------------------------- training
    def _loss(self, outputs: list[torch.Tensor], batch: Mapping[str, Any], stage: str) -> torch.Tensor:
        terms = self.loss(outputs, batch["targets"], self.net.anchors, self.net.strides)
        n = len(batch["images"])
        for name in (*LOSS_TERMS, "total"):
            self.log(f"{stage}/loss_{name}", terms[name], batch_size=n, on_step=stage == "train", on_epoch=True,
                     prog_bar=name == "total", sync_dist=stage != "train")
        return terms["total"]

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        return self._loss(self(batch["images"]), batch, "train")

    # ----------------------------------------------------------------------------------- evaluation
    def predict_frames(self, batch: Mapping[str, Any], outputs: list[torch.Tensor] | None = None,
                       min_score: float | None = None) -> list[dict[str, torch.Tensor]]:
        """Detections of a batch in the ORIGINAL images' pixels: ``boxes`` (N, 4) xyxy, ``scores``,
        ``labels`` (N,) class indices, ``centres`` (N, 2) (x, y) of maximal objectness.

        Args:
            min_score: score threshold before NMS; None: ``conf_threshold`` (what the mAP sees). The hand-over
                passes ``detections_min_score``: a box below it only ever suppresses boxes below it, so the
                detections above it are the same, found without NMS over thousands of low-score candidates.
        """
        if not self.net.has_anchors:
            raise ValueError("the detector has no anchors (train it, or load a trained checkpoint)")
        if outputs is None:
            outputs = self(batch["images"])
        hp = self.hparams
        threshold = hp.conf_threshold
        if min_score is not None:  # postprocess keeps scores > threshold: just below min_score keeps scores >= it
            threshold = max(threshold, float(np.nextafter(np.float32(min_score), np.float32(-np.inf))))
        dets = postprocess(outputs, self.net.anchors, self.net.strides, threshold, hp.iou_threshold,
                           hp.max_detections, hp.pre_nms_topk)
        out = []
        for i, d in enumerate(dets):
            affine, hw = batch["affine"][i].to(d["boxes"]), tuple(int(v) for v in batch["orig_size"][i])
            centres = boxes_to_original_torch(d["centres"].repeat(1, 2), affine, hw)[:, :2]
            out.append({"boxes": boxes_to_original_torch(d["boxes"], affine, hw), "scores": d["scores"],
                        "labels": d["labels"], "centres": centres, "input_boxes": d["boxes"]})
        return out

    def _eval_step(self, batch: Mapping[str, Any], batch_idx: int, stage: str) -> None:
        outputs = self(batch["images"])
        self._loss(outputs, batch, stage)
        preds = self.predict_frames(batch, outputs)
        targets = [{"boxes": b.to(self.device), "labels": c.to(self.device)}
                   for b, c in zip(batch["gt_boxes"], batch["gt_labels"], strict=True)]
        self.metrics[stage].update([{k: p[k] for k in ("boxes", "scores", "labels")} for p in preds], targets)
        if stage == "test":
            self._detections.extend(self.handover(batch, preds))
        if stage == "val" and batch_idx == 0:  # the picture callback draws as many of them as it is set to
            targets_in = batch["targets"].detach().cpu()
            self.vis_batch = {
                "images": batch["images"].detach().cpu(),
                "pred": [{key: p[key].detach().cpu() for key in ("input_boxes", "scores", "labels")} for p in preds],
                "gt": [targets_in[targets_in[:, 0] == i, 1:] for i in range(len(preds))],
            }

    def handover(self, batch: Mapping[str, Any], preds: list[dict[str, torch.Tensor]]) -> list[Detection]:
        """The batch's detections with a score >= ``detections_min_score`` as :class:`Detection` records."""
        out = []
        class_ids = self.classes.ids
        for name, p, (h, w) in zip(batch["frame"], preds, batch["orig_size"].tolist(), strict=True):
            keep = p["scores"] >= self.hparams.detections_min_score
            out.extend(detections_from_prediction(name, p["boxes"][keep], p["scores"][keep], p["labels"][keep],
                                                  p["centres"][keep], (h, w), class_ids))
        return out

    def predict_step(self, batch: Mapping[str, Any], batch_idx: int) -> list[dict[str, Any]]:
        """``trainer.predict``: the batch's detections (score >= ``detections_min_score``) as the JSON objects
        of a detections file (``Detection.to_json``; plain dicts, which Lightning's output handling accepts)."""
        preds = self.predict_frames(batch, min_score=self.hparams.detections_min_score)
        return [d.to_json() for d in self.handover(batch, preds)]

    def _eval_epoch_end(self, stage: str) -> dict[str, Any]:
        result = self.metrics[stage].compute()
        self.metrics[stage].reset()
        table = {key: float(result[key]) for key in ("map", "map_50", "map_75")}
        table["per_class"] = {name: (float(result["map_50_per_class"][c]), float(result["map_per_class"][c]))
                              for c, name in enumerate(self.classes.names[:self.net.num_classes])
                              if bool(result["classes_present"][c])}
        for key in ("map", "map_50", "map_75"):
            self.log(f"{stage}/{key}", table[key])
        for name, (ap50, ap) in table["per_class"].items():
            self.log(f"{stage}/map_50/{name}", ap50)
            self.log(f"{stage}/map/{name}", ap)
        self.last_results[stage] = {"table": table, "raw": {k: v.detach().cpu() for k, v in result.items()}}
        return table

    def validation_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "val")

    def on_validation_epoch_end(self) -> None:
        if not self.trainer.sanity_checking:
            self._eval_epoch_end("val")
        else:
            self.metrics["val"].reset()

    def test_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "test")

    def on_test_epoch_start(self) -> None:
        self._detections = []

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")
        detections = self._detections
        if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
            parts: list[list[Detection] | None] = [None] * dist.get_world_size()
            dist.all_gather_object(parts, detections)
            detections = sorted((d for part in parts for d in part), key=lambda d: (d.frame, -d.score))
        if self.trainer.is_global_zero:
            path = self.hparams.detections_file or Path(self.trainer.default_root_dir) / "detections_test.json"
            self.last_results["test"]["detections_file"] = str(save_detections(path, detections))

    def format_results(self, stage: str) -> str:
        """The stage's last mAP table (percent), for the console."""
        entry = self.last_results.get(stage)
        if entry is None:
            return f"(no {stage} results)"
        text = f"{stage} split, COCO box mAP (percent)\n" + format_table(entry["raw"], self.classes.names)
        if "detections_file" in entry:
            text += f"\ndetections written to {entry['detections_file']}"
        return text

    # ----------------------------------------------------------------------------------- optimiser
    def configure_optimizers(self) -> dict[str, Any]:
        decay, no_decay = [], []
        for p in self.net.parameters():  # no weight decay on BatchNorm and biases
            (no_decay if p.ndim <= 1 else decay).append(p)
        optimizer = self.optimizer_factory(params=[{"params": decay}, {"params": no_decay, "weight_decay": 0.0}])
        if self.scheduler_factory is None:
            return {"optimizer": optimizer}
        extra = {}
        if getattr(self.scheduler_factory, "keywords", {}).get("total_steps", 0) is None:
            extra["total_steps"] = int(self.trainer.estimated_stepping_batches)
        scheduler = self.scheduler_factory(optimizer=optimizer, **extra)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
