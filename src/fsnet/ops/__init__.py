"""Point-cloud ops of the 3DGC network, one op per module (kernels in ``csrc/``, compiled on first use).

- :func:`knn` (k nearest neighbours, self excluded) and :func:`squared_distances`;
  :func:`nearest_index` (nearest reference point, for nearest upsampling).
- :func:`gather_points` (rows by per-batch-element indices) and :func:`flat_index`.
- :func:`unit_vectors` and :func:`neighbor_directions` (unit vectors to the neighbours).
- :func:`farthest_point_sample`, :func:`pool_sample_indices` (which points a pooling layer keeps),
  :func:`spatial_order` (a Z-order curve to order work).
- :func:`support_max`: the neighbour max of the 3DGC layers, native kernel or chunked torch ops
  (:func:`chunk_elements`: the chunk size for a device).
- :func:`gather_sum_`: gathered rows added in place, with ReLU (native kernel only).
- :func:`chamfer_distance`: the weighted squared Chamfer distance (FS-Net's reconstruction loss and metric).
- :func:`randperm_prefix`: the first entries of ``torch.randperm`` (the point sampler's draw), native kernel
  or torch.
- :mod:`~fsnet.ops.backend`: :data:`KERNEL_BACKENDS` and the rule of when the native kernel runs;
  :mod:`~fsnet.ops.native`: building and loading it.

Modules named like their op (``knn``, ``support_max``) are shadowed here by the function: import from
``fsnet.ops`` or with ``from fsnet.ops.knn import ...``.
"""

from fsnet.ops.backend import KERNEL_BACKENDS, check_backend, native_applicable, use_native
from fsnet.ops.chamfer import chamfer_distance
from fsnet.ops.directions import neighbor_directions, unit_vectors
from fsnet.ops.gather import flat_index, gather_points
from fsnet.ops.gather_sum import gather_sum_
from fsnet.ops.knn import knn, squared_distances
from fsnet.ops.native import native_kernel, native_kernel_error
from fsnet.ops.nearest import nearest_index
from fsnet.ops.randperm_prefix import randperm_prefix
from fsnet.ops.sampling import POOL_SAMPLING_MODES, farthest_point_sample, pool_sample_indices, spatial_order
from fsnet.ops.support_max import (
    ACCELERATOR_CHUNK_ELEMS,
    DEFAULT_CHUNK_ELEMS,
    ChunkedSupportMax,
    NativeSupportMax,
    chunk_elements,
    support_max,
)
from fsnet.ops.validation import check_points

__all__ = [name for name in dir() if not name.startswith("_")]
