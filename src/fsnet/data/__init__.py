"""Data: the NOCS-layout reader/writer, per-object point samples and whole frames, augmentation, the Lightning
DataModules (per-object for the pose network, frames for the detector)."""

from fsnet.data.components.detections import (
    Detection,
    detections_from_prediction,
    load_detections,
    save_detections,
)
from fsnet.data.components.nocs_layout import NocsFrame, NocsLayout, write_frame
from fsnet.data.nocs_datamodule import NocsDataModule
from fsnet.data.nocs_frame_datamodule import NocsFrameDataModule

__all__ = [name for name in dir() if not name.startswith("_")]
