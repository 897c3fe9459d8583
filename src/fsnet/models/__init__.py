"""LightningModules (FS-Net's ``fsnet_module``, the 2D ``detector_module``), the pose loss and read-out;
networks live in ``components/``."""

from fsnet.models.detector_module import DetectorModule
from fsnet.models.fsnet_module import FSNetModule
from fsnet.models.losses import FSNetLoss
from fsnet.models.prediction import predict_pose

__all__ = ["DetectorModule", "FSNetLoss", "FSNetModule", "predict_pose"]
