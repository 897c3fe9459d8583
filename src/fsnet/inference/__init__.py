"""Using trained models: self-describing checkpoints, the pose estimator on new RGB-D frames, and the
evaluation loop behind ``fsnet-eval``.

- :mod:`.checkpoint`: what a checkpoint carries to be used on its own, and reading it with clear errors;
- :mod:`.frame_poses`: :class:`FramePoses` / :class:`ObjectPose`, what estimation returns;
- :mod:`.pose_estimator`: :class:`PoseEstimator` (detector + FS-Net on a frame);
- :mod:`.split_run`: the frame loop of ``fsnet-eval`` (every image of a test split, timed per stage);
- :mod:`.nocs_eval`: a NOCS-layout split through the estimator, written as NOCS result files;
- :mod:`.bop_eval`: a BOP folder's test targets through it, written as a BOP results CSV (ADD(-S)).
"""

from fsnet.inference.checkpoint import CheckpointError, load_checkpoint
from fsnet.inference.frame_poses import STAGES, FramePoses, ObjectPose
from fsnet.inference.pose_estimator import PoseEstimator

__all__ = ["STAGES", "CheckpointError", "FramePoses", "ObjectPose", "PoseEstimator", "load_checkpoint"]
