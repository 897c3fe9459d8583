"""3D graph convolution (3DGC, Lin et al. 2020) as FS-Net uses it, written for speed on CPU.

The layers run on the point-cloud ops of :mod:`fsnet.ops` (kNN, neighbour directions, the neighbour max
:func:`~fsnet.ops.support_max`, pooling choice, nearest upsampling), one layer per module:

- :class:`SurfaceConv`: per point and kernel, the sum over supports of the max over neighbours of
  ``ReLU(cos(direction, support))``.
- :class:`GraphConv`: one linear map gives a centre feature and S support features; output
  ``centre_i + sum_s max_j ReLU(cos(d_ij, k_s)) * support_{j,s}``. Every output channel has its own S
  support directions (as in the reference implementation).
- :class:`GraphPool`: max of features over the nearest neighbours, then keep ``N / rate`` points.
- :class:`GCN3DEncoder`: surface conv -> conv -> pool -> conv -> conv -> pool -> conv on a
  :class:`Topology` (the neighbour graphs of one forward pass), returning a :class:`PointFeatures`
  (features at their own resolution plus the nearest-upsampling indices). The heads' first layers use
  :meth:`PointFeatures.project` (nearest upsampling commutes with a linear map, so each resolution is
  projected on its own points).
"""

from fsnet.models.components.gcn3d.encoder import GCN3DEncoder, Topology
from fsnet.models.components.gcn3d.graph_conv import GraphConv
from fsnet.models.components.gcn3d.graph_pool import GraphPool
from fsnet.models.components.gcn3d.point_features import PointFeatures
from fsnet.models.components.gcn3d.surface_conv import SurfaceConv

__all__ = [name for name in dir() if not name.startswith("_")]
