"""The BOP data set format (LINEMOD, LM-O and the project's synthetic instance-level data), one concept per
module:

- :mod:`.paths`: where each file of the layout lives (names, ids, folders);
- :mod:`.ply`: PLY meshes (the object models), read and written;
- :mod:`.models_info`: ``models_info.json`` (diameters, extents, symmetries);
- :mod:`.layout`: the reader (:class:`BopLayout`, :class:`BopScene`, :class:`BopImage`, test targets);
- :mod:`.check`: checking a folder (``fsnet-data check``);
- :mod:`.results`: BOP results CSV files (``fsnet-score --bop``);
- :mod:`.writer`: writing models, ``models_info.json``, ``camera.json``, images, masks, the per-scene JSON
  files and ``test_targets_bop19.json`` (used by fsnet-synth).
"""

from fsnet.formats.bop.check import (
    DEFAULT_BBOX_TOL_PX,
    ImageCheck,
    check_image,
    check_models,
    check_scene,
    check_targets,
)
from fsnet.formats.bop.layout import (
    BOP_UNIT_M,
    MODELS_EVAL_DIR,
    BopGroundTruth,
    BopImage,
    BopLayout,
    BopScene,
    BopTarget,
    bop_box_to_yxyx,
    is_bop_root,
)
from fsnet.formats.bop.models_info import ModelInfo, parse_model_info, read_models_info
from fsnet.formats.bop.paths import model_name
from fsnet.formats.bop.ply import PlyMesh, read_ply
from fsnet.formats.bop.results import BopEstimate, parse_results, read_results, write_results

__all__ = [name for name in dir() if not name.startswith("_")]
