"""Data: per-object point samples and whole frames, augmentation, the Lightning DataModules (per-object for
the pose network, frames for the detector). The file formats they read live in :mod:`fsnet.formats`."""

from fsnet.data.nocs_datamodule import NocsDataModule
from fsnet.data.nocs_frame_datamodule import NocsFrameDataModule

__all__ = [name for name in dir() if not name.startswith("_")]
