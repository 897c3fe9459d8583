"""Plain ``nn.Module`` networks wrapped by the LightningModules: 3DGC, FS-Net (and its residual part alone), PointNet,
rotation heads, Chamfer; YOLOv3 with its box coding, loss, post-processing, anchors and Darknet weights."""

from fsnet.models.components.anchors import kmeans_anchors
from fsnet.models.components.darknet_weights import load_darknet_weights, save_darknet_weights
from fsnet.models.components.fsnet_net import FSNet, count_parameters
from fsnet.models.components.gcn3d import GCN3DEncoder
from fsnet.models.components.pointnet import PointNetEncoder, ResidualPointNet
from fsnet.models.components.residual_net import ResidualNet
from fsnet.models.components.rotation_heads import RotationHead
from fsnet.models.components.yolo import YOLOv3
from fsnet.models.components.yolo_loss import YoloLoss
from fsnet.models.components.yolo_postprocess import postprocess
from fsnet.ops.chamfer import chamfer_distance

__all__ = [name for name in dir() if not name.startswith("_")]
