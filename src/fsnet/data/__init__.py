"""Data: the NOCS-layout reader/writer, per-object point samples, augmentation, the Lightning DataModule."""

from fsnet.data.components.detections import Detection, load_detections, save_detections
from fsnet.data.components.nocs_layout import NocsFrame, NocsLayout, write_frame
from fsnet.data.nocs_datamodule import NocsDataModule

__all__ = [name for name in dir() if not name.startswith("_")]
