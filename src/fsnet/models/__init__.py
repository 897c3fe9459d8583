"""LightningModules (FS-Net's ``fsnet_module``, its residual part's ``residual_module``, both on the evaluation of
``pose_module``; the 2D ``detector_module``), the pose losses and read-out; networks live in ``components/``."""

from fsnet.models.detector_module import DetectorModule
from fsnet.models.fsnet_module import FSNetModule
from fsnet.models.losses import FSNetLoss, ResidualLoss
from fsnet.models.pose_module import PoseModule
from fsnet.models.prediction import predict_pose
from fsnet.models.residual_module import ResidualModule

__all__ = ["DetectorModule", "FSNetLoss", "FSNetModule", "PoseModule", "ResidualLoss", "ResidualModule", "predict_pose"]
