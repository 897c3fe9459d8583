"""Geometric check of a frame's labels: do the depth, the NOCS map and the models agree with the label poses?

For every labelled instance the depth pixels of its mask are back-projected with the camera intrinsics
(``X = z K^-1 [col, row, 1]``, camera frame, metres) and compared with

* the NOCS map, when the frame has one: the label's pose applied to the model point stored at the pixel,
  ``s R p + T`` (``p`` decoded by :func:`fsnet.formats.nocs.coord.decode_coord`: BGR, z flipped). The
  *median* distance over the instance's pixels must be at most ``distance_m``;
* the model's bounding box: in the object frame (``R^T (X - T)``, metres) at least ``min_inside`` of the
  points must lie inside the box of extents ``s * size`` grown by ``margin_m`` on every side.

A wrong translation fails both; a wrong rotation or scale fails the NOCS-map comparison (and the box test
unless the box happens to cover the moved points: a scale that is too large cannot be seen without a NOCS
map). See :class:`GeometryTolerances` for why the default tolerances are what they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fsnet.constants import DEPTH_UNIT_M, MASK_BACKGROUND, category_name
from fsnet.formats.nocs.layout import NocsFrame
from fsnet.geometry.camera import depth_to_points, intrinsics_from_dict


@dataclass(frozen=True)
class GeometryTolerances:
    """How far depth may disagree with a label before the geometric check reports the instance.

    The statistics are robust so that sensor noise and missing pixels do not matter: depth noise of an RGB-D
    sensor is about sigma(z) = 1 mm + 1.5 mm/m^2 z^2 along the ray (fsnet-synth's sensor model, close to the
    structured-light camera of NOCS-REAL): 2.5 mm at 1 m, 7 mm at 2 m. Missing pixels (depth 0) are skipped.

    Attributes:
        distance_m: largest median distance (metres) between the depth points and the label pose applied
            to the NOCS map. The median of |noise| is 0.67 sigma, under 5 mm up to 2 m; the 8-bit NOCS map
            adds at most 0.5/255 of the diagonal per axis (under 1 mm for a 30 cm object) and NOCS-REAL's
            annotated poses are off by about a centimetre. 2 cm covers these, while the errors the check is
            for move the points much further: 0.5 m of translation, or a 90 degree turn or a factor 2 in scale
            of an object 10 cm across (about 5 cm).
        margin_m: growth of the model's box on every side (metres): about 3 sigma at 2 m.
        min_inside: smallest fraction of the depth points inside the grown box. Real depth has mixed pixels
            along the object's outline (background depth inside the mask); a band of one pixel is a fifth of
            the pixels of an object 20 pixels across.
        min_points: instances with fewer depth points are not judged (too few for the statistics).
    """

    distance_m: float = 0.02
    margin_m: float = 0.02
    min_inside: float = 0.8
    min_points: int = 20

    def __post_init__(self) -> None:
        if not (self.distance_m > 0 and self.margin_m >= 0 and 0 <= self.min_inside <= 1
                and self.min_points >= 1):
            raise ValueError(f"GeometryTolerances: expected distance_m > 0, margin_m >= 0, 0 <= min_inside "
                             f"<= 1 and min_points >= 1, got {self}")


@dataclass(frozen=True)
class InstanceGeometry:
    """What the geometric check measured for one labelled instance.

    Attributes:
        instance_id: the instance's id in the mask.
        class_id: its class (1..6).
        num_points: depth points of its mask (pixels with a measurement).
        median_distance_m: median distance (metres) to ``s R p + T`` of the NOCS map; None without a map.
        inside_fraction: fraction of the points inside the model's box grown by the margin.
    """

    instance_id: int
    class_id: int
    num_points: int
    median_distance_m: float | None
    inside_fraction: float

    def problems(self, tol: GeometryTolerances) -> list[str]:
        """What disagrees with ``tol`` (empty when the instance is fine or has too few points to judge)."""
        if self.num_points < tol.min_points:
            return []
        out = []
        if self.median_distance_m is not None and self.median_distance_m > tol.distance_m:
            out.append(f"depth points lie {100 * self.median_distance_m:.1f} cm (median over "
                       f"{self.num_points} pixels) from the label pose applied to the NOCS map "
                       f"(tolerance {100 * tol.distance_m:g} cm)")
        if self.inside_fraction < tol.min_inside:
            out.append(f"{100 * self.inside_fraction:.0f} % of {self.num_points} depth points lie inside the "
                       f"model's box under the label pose, grown by {100 * tol.margin_m:g} cm (expected "
                       f">= {100 * tol.min_inside:g} %)")
        return out


def compare_with_pose(points: np.ndarray, model_points: np.ndarray | None, scale: float, rotation: np.ndarray,
                      translation: np.ndarray, size: np.ndarray, margin_m: float) -> tuple[float | None, float]:
    """Median distance to the NOCS map and fraction inside the grown box for one instance's depth points.

    Args:
        points: (N, 3) back-projected depth, metres, camera frame.
        model_points: (N, 3) decoded NOCS map at the same pixels (normalised model frame), or None.
        scale: the label's ``s`` (normalised model -> metres).
        rotation: (3, 3) object -> camera.
        translation: (3,) metres, camera frame.
        size: (3,) model-space extents (metric extents are ``s * size``).
        margin_m: growth of the box on every side, metres.

    Returns:
        (median distance in metres or None without ``model_points``, fraction of points inside the box).
    """
    if len(points) == 0:
        return None, 1.0
    median = None
    if model_points is not None:
        predicted = scale * model_points @ rotation.T + translation
        median = float(np.median(np.linalg.norm(points - predicted, axis=1)))
    local = (points - translation) @ rotation  # R^T (X - T), metres, object frame
    half = 0.5 * scale * np.asarray(size, dtype=np.float64) + margin_m
    inside = float(np.mean(np.all(np.abs(local) <= half, axis=1)))
    return median, inside


def measure_frame(frame: NocsFrame, intrinsics: dict[str, float],
                  tol: GeometryTolerances = GeometryTolerances()) -> list[InstanceGeometry]:
    """Measure every labelled instance of a frame (see the module doc).

    Args:
        frame: a frame whose files :func:`fsnet.formats.nocs.check_frame` accepts (its label is completed
            from the models, so ``frame.layout`` is needed when the label has no ``size``).
        intrinsics: ``{fx, fy, cx, cy}`` pixels (e.g. :meth:`NocsLayout.intrinsics`).
        tol: supplies the box margin.
    """
    label = frame.load_label()
    depth, mask = frame.load_depth(), frame.load_mask()
    coord = frame.load_coord() if frame.has_coord() else None
    K = intrinsics_from_dict(intrinsics, dtype=torch.float64)
    points, pixels = depth_to_points(depth, K, mask=mask != MASK_BACKGROUND, depth_scale=DEPTH_UNIT_M)
    points, pixels = points.numpy(), pixels.numpy()
    ids = mask[pixels[:, 0], pixels[:, 1]]
    out = []
    for i, iid in enumerate(np.asarray(label["instance_ids"]).astype(np.int64).tolist()):
        sel = ids == iid
        rows, cols = pixels[sel, 0], pixels[sel, 1]
        model_points = coord[rows, cols].astype(np.float64) if coord is not None else None
        median, inside = compare_with_pose(
            points[sel], model_points, float(label["scales"][i]), label["rotations"][i].astype(np.float64),
            label["translations"][i].astype(np.float64), label["size"][i], tol.margin_m)
        out.append(InstanceGeometry(iid, int(label["class_ids"][i]), int(sel.sum()), median, inside))
    return out


def geometry_problems(frame: NocsFrame, intrinsics: dict[str, float],
                      tol: GeometryTolerances = GeometryTolerances()) -> list[str]:
    """``"<label file>: instance <id> (<category>): <what disagrees>"`` lines for one frame's instances.

    Args:
        frame: see :func:`measure_frame`.
        intrinsics: ``{fx, fy, cx, cy}`` pixels.
        tol: the tolerances.
    """
    lines = []
    for inst in measure_frame(frame, intrinsics, tol):
        for what in inst.problems(tol):
            lines.append(f"{frame.label_path}: instance {inst.instance_id} ({category_name(inst.class_id)}): "
                         f"{what}")
    return lines
