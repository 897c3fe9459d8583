"""Lightning callbacks: RNG state in checkpoints (exact resume) and TensorBoard pictures."""

from fsnet.callbacks.detection_images import DetectionImageLogger
from fsnet.callbacks.pose_images import PoseImageLogger
from fsnet.callbacks.rng_state import RngStateCheckpoint

__all__ = ["DetectionImageLogger", "PoseImageLogger", "RngStateCheckpoint"]
