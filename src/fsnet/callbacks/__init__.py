"""Lightning callbacks: RNG state and the self-description in checkpoints, TensorBoard pictures."""

from fsnet.callbacks.checkpoint_description import CheckpointDescription
from fsnet.callbacks.detection_images import DetectionImageLogger
from fsnet.callbacks.pose_images import PoseImageLogger
from fsnet.callbacks.rng_state import RngStateCheckpoint

__all__ = ["CheckpointDescription", "DetectionImageLogger", "PoseImageLogger", "RngStateCheckpoint"]
