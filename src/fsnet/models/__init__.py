"""LightningModules (``fsnet_module``), the loss and the pose read-out; networks live in ``components/``."""

from fsnet.models.fsnet_module import FSNetModule
from fsnet.models.losses import FSNetLoss
from fsnet.models.prediction import predict_pose

__all__ = ["FSNetLoss", "FSNetModule", "predict_pose"]
