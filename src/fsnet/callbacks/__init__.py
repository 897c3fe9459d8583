"""Lightning callbacks: RNG state (exact resume) and the self-description in checkpoints, a clean stop on
SIGTERM / SIGINT and TensorBoard pictures."""

from fsnet.callbacks.checkpoint_description import CheckpointDescription
from fsnet.callbacks.detection_images import DetectionImageLogger
from fsnet.callbacks.pose_images import PoseImageLogger
from fsnet.callbacks.rng_state import RngStateCheckpoint
from fsnet.callbacks.signal_stop import SignalStop, StoppedBySignal

__all__ = ["CheckpointDescription", "DetectionImageLogger", "PoseImageLogger", "RngStateCheckpoint", "SignalStop",
           "StoppedBySignal"]
