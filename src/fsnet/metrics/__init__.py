"""Metrics (torchmetrics): NOCS-convention pose mAP with the plain reference transcription it is checked against,
ADD(-S) accuracy of instance-level poses (LINEMOD), and COCO-style 2D box mAP for the detector; the
``metrics.json`` document."""

from fsnet.metrics.add_accuracy import AddAccuracy
from fsnet.metrics.detection_map import DetectionMAP
from fsnet.metrics.metrics_document import metrics_document
from fsnet.metrics.nocs_map import HEADLINE_KEYS, NocsPoseMAP, format_table, headline

__all__ = ["HEADLINE_KEYS", "AddAccuracy", "DetectionMAP", "NocsPoseMAP", "format_table", "headline",
           "metrics_document"]
