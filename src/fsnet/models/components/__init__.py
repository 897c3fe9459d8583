"""Plain ``nn.Module`` networks wrapped by the LightningModules: 3DGC, FS-Net, PointNet, rotation heads, Chamfer."""

from fsnet.models.components.chamfer import chamfer_distance
from fsnet.models.components.fsnet_net import FSNet, count_parameters
from fsnet.models.components.gcn3d import GCN3DEncoder
from fsnet.models.components.pointnet import PointNetEncoder, ResidualPointNet
from fsnet.models.components.rotation_heads import RotationHead

__all__ = [name for name in dir() if not name.startswith("_")]
