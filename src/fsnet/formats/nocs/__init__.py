"""The NOCS dataset format (NOCS-REAL and the project's synthetic data), one file concept per module.

- :mod:`.layout`: the folder layout, its constants and the reader (:class:`NocsLayout`, :class:`NocsFrame`);
- :mod:`.coord`: the NOCS map (``NNNN_coord.png``);
- :mod:`.meta`: ``NNNN_meta.txt``;
- :mod:`.labels`: the label pickles (``NNNN_label.pkl``): keys, dtypes, checks, completion;
- :mod:`.obj`: the normalised models (``obj_models/real_{split}/*.obj``);
- :mod:`.check`: checking a frame (``fsnet-data check``);
- :mod:`.geometry_check`: checking a frame's label poses against its depth, NOCS map and models;
- :mod:`.writer`: writing frames and split lists.

The dataset card, shared with the BOP layout, is :mod:`fsnet.formats.dataset_card`.
"""

from fsnet.formats.nocs.check import DEFAULT_BBOX_TOL_PX, FrameCheck, check_frame, consistency_problems
from fsnet.formats.nocs.coord import decode_coord, encode_coord
from fsnet.formats.nocs.geometry_check import (
    GeometryTolerances,
    InstanceGeometry,
    compare_with_pose,
    geometry_problems,
    measure_frame,
)
from fsnet.formats.nocs.labels import (
    DEFAULT_ROT_TOL,
    LABEL_BASE_KEYS,
    LABEL_FILLED_KEYS,
    LABEL_KEYS,
    canonical_label,
    complete_label,
    label_problems,
    pose_matrices,
)
from fsnet.formats.nocs.layout import (
    MODELS_DIR,
    REQUIRED_FILES,
    SPLITS,
    SUBSET_DIR,
    SUFFIXES,
    IncompleteDatasetError,
    NocsFrame,
    NocsLayout,
    check_split,
    frame_name,
    frame_prefix,
    models_dir,
    relative_frame_parts,
)
from fsnet.formats.nocs.meta import MetaEntry, format_meta, parse_meta
from fsnet.formats.nocs.obj import obj_extents, read_obj_vertices
from fsnet.formats.nocs.writer import PICKLE_PROTOCOL, write_frame, write_split_list

__all__ = [name for name in dir() if not name.startswith("_")]
