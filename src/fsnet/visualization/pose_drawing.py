"""3D boxes and object axes drawn onto RGB images (pure numpy / OpenCV, no state)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

from fsnet.geometry.boxes import box_edges, make_rt, project_box
from fsnet.geometry.camera import project_points

TRUE_COLOUR = (255, 255, 255)
"""Ground-truth boxes: white."""
PRED_COLOUR = (0, 160, 255)
"""Predicted boxes: orange-blue (RGB)."""
AXIS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
"""Object x, y, z axes: red, green, blue (RGB)."""
LABEL_COLOUR = (255, 255, 0)


def draw_box(image: np.ndarray, corners_uv: np.ndarray, colour: tuple[int, int, int], thickness: int = 2) -> None:
    """Draw the 12 edges of a projected box (8, 2) pixels onto an RGB uint8 image, in place."""
    for a, b in box_edges().tolist():
        pa, pb = corners_uv[a], corners_uv[b]
        if np.isfinite(pa).all() and np.isfinite(pb).all():
            cv2.line(image, tuple(int(v) for v in pa), tuple(int(v) for v in pb), colour, thickness, cv2.LINE_AA)


def draw_axes(image: np.ndarray, R: np.ndarray, t: np.ndarray, size: np.ndarray, K: np.ndarray,
              thickness: int = 2) -> None:
    """Draw an object's x, y, z axes (red, green, blue) from its centre to its box faces, in place.

    Args:
        image: (H, W, 3) uint8 RGB.
        R: (3, 3) object-to-camera rotation; t: (3,) metres; size: (3,) box side lengths, metres.
        K: (3, 3) intrinsics.
    """
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    half = 0.5 * np.asarray(size, dtype=np.float64)
    points = np.concatenate([t[None], t[None] + (R * half[None, :]).T])  # centre, then the 3 axis ends
    if (points[:, 2] <= 1e-6).any():  # behind the camera: nothing sensible to draw
        return
    uv = project_points(torch.from_numpy(points), torch.as_tensor(np.asarray(K, dtype=np.float64))).numpy()
    centre = tuple(int(v) for v in uv[0])
    for end, colour in zip(uv[1:], AXIS_COLOURS, strict=True):
        cv2.line(image, centre, tuple(int(v) for v in end), colour, thickness, cv2.LINE_AA)


def project_pose_box(R: np.ndarray, t: np.ndarray, size: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(8, 2) pixel corners of the box of ``size`` (metres) placed by ``[R | t]``."""
    rt = make_rt(torch.as_tensor(np.asarray(R, dtype=np.float64)), torch.as_tensor(np.asarray(t, dtype=np.float64)))
    return project_box(rt, torch.as_tensor(np.asarray(size, dtype=np.float64)),
                       torch.as_tensor(np.asarray(K, dtype=np.float64))).numpy()


def draw_pose(image: np.ndarray, R: np.ndarray, t: np.ndarray, size: np.ndarray, K: np.ndarray,
              colour: tuple[int, int, int], label: str | None = None, axes: bool = True) -> None:
    """Draw one object's 3D box (and axes, and a label at its top-left corner) onto an RGB image, in place."""
    if float(np.asarray(t)[2]) <= 1e-6:
        return
    uv = project_pose_box(R, t, size, K)
    draw_box(image, uv, colour)
    if axes:
        draw_axes(image, R, t, size, K)
    finite = uv[np.isfinite(uv).all(axis=1)]
    if label and len(finite):
        x, y = finite.min(axis=0)
        cv2.putText(image, label, (int(x), max(int(y) - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, LABEL_COLOUR, 1,
                    cv2.LINE_AA)


def draw_frame_poses(color: np.ndarray, K: np.ndarray, predicted: Sequence[tuple],
                     ground_truth: Sequence[tuple] = ()) -> np.ndarray:
    """A copy of a colour image with ground-truth (white) and predicted (coloured, with axes and labels) boxes.

    Args:
        color: (H, W, 3) uint8 RGB.
        K: (3, 3) intrinsics.
        predicted: ``(R, t, size, label)`` per predicted object (metres).
        ground_truth: ``(R, t, size)`` per ground-truth object.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    image = np.ascontiguousarray(np.asarray(color, dtype=np.uint8).copy())
    for R, t, size in ground_truth:
        draw_pose(image, R, t, size, K, TRUE_COLOUR, axes=False)
    for R, t, size, label in predicted:
        draw_pose(image, R, t, size, K, PRED_COLOUR, label)
    return image


def crop_around(image: np.ndarray, uv: np.ndarray, size: int = 256) -> np.ndarray:
    """A square crop of ``size`` pixels around the projected box (resized so the box fits)."""
    h, w = image.shape[:2]
    finite = uv[np.isfinite(uv).all(axis=1)]
    if len(finite) == 0:
        return cv2.resize(image, (size, size))
    (x0, y0), (x1, y1) = finite.min(axis=0), finite.max(axis=0)
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0, 32) * 0.65
    xa, xb = int(max(0, cx - half)), int(min(w, cx + half))
    ya, yb = int(max(0, cy - half)), int(min(h, cy + half))
    if xb <= xa or yb <= ya:
        return cv2.resize(image, (size, size))
    return cv2.resize(image[ya:yb, xa:xb], (size, size))
