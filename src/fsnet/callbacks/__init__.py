"""Lightning callbacks: RNG state in checkpoints (exact resume), a clean stop on SIGTERM / SIGINT and TensorBoard
pictures."""

from fsnet.callbacks.detection_images import DetectionImageLogger
from fsnet.callbacks.pose_images import PoseImageLogger
from fsnet.callbacks.rng_state import RngStateCheckpoint
from fsnet.callbacks.signal_stop import SignalStop, StoppedBySignal

__all__ = ["DetectionImageLogger", "PoseImageLogger", "RngStateCheckpoint", "SignalStop", "StoppedBySignal"]
