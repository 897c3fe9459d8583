"""Pose error functions (small and pure, in the style of bop_toolkit's ``pose_error.py``).

Rotation errors in degrees, translation errors in centimetres (inputs in metres), ADD / ADD-S in the
unit of the model points and translations. All take leading batch dimensions ``(...)``.

NOCS rules (``docs/evaluation.md``): the rotation error is the geodesic angle, except for bottle,
bowl, can and a mug whose handle is hidden, where it is the angle between the two y axes.
"""

from __future__ import annotations

import math

import torch

from fsnet.geometry.boxes import make_rt, transform_points
from fsnet.geometry.checks import check_mask, check_matrices, check_pose, check_vectors
from fsnet.geometry.symmetry import symmetric_about_y_mask


def remove_scale(sR: torch.Tensor) -> torch.Tensor:
    """Divide each (scaled) rotation s R by s = cbrt(det(s R)).

    NOCS result files store s R in the top-left 3x3 block of their 4x4 poses. Where det <= 0 (not a
    scaled rotation: a degenerate prediction) the result is NaN, so every error computed from it is NaN
    and fails every threshold, instead of stopping a whole evaluation.

    Args:
        sR: (..., 3, 3) scaled rotations.

    Returns:
        (..., 3, 3) rotations.

    Example:
        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> R = rotation_about_y(torch.tensor(0.3, dtype=torch.float64))
        >>> torch.allclose(remove_scale(2.5 * R), R)
        True
    """
    sR = check_matrices(sR, "sR")
    det = torch.linalg.det(sR)
    s = torch.where(det > 0, det, torch.full_like(det, math.nan)).pow(1.0 / 3.0)
    return sR / s[..., None, None]


def rotation_error_deg(R_pred: torch.Tensor, R_gt: torch.Tensor,
                       symmetric: torch.Tensor | bool | None = None) -> torch.Tensor:
    """Rotation error in degrees; scale is removed from both inputs first.

    Args:
        R_pred: (..., 3, 3) predicted rotations, or scaled rotations s R.
        R_gt: (..., 3, 3) ground-truth rotations (or s R), broadcastable with R_pred.
        symmetric: optional (...) bool; where True, the angle between the y axes (R[..., :, 1]) only,
            so any rotation about the object's y axis costs nothing.

    Returns:
        (...) degrees in [0, 180]; NaN where an input is degenerate (det <= 0).

    Example:
        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> R = rotation_about_y(torch.tensor(math.radians(30.0), dtype=torch.float64))
        >>> I = torch.eye(3, dtype=torch.float64)
        >>> rotation_error_deg(R, I).round(decimals=6).tolist()
        30.0
        >>> rotation_error_deg(R, I, symmetric=True).round(decimals=6).tolist()  # a turn about y costs nothing
        0.0
    """
    R_pred = remove_scale(check_matrices(R_pred, "R_pred"))
    R_gt = remove_scale(check_matrices(R_gt, "R_gt"))
    try:
        R_pred, R_gt = torch.broadcast_tensors(R_pred, R_gt)
    except RuntimeError:
        raise ValueError(
            f"R_pred {tuple(R_pred.shape)} and R_gt {tuple(R_gt.shape)} do not broadcast"
        ) from None
    trace = (R_pred * R_gt).sum(dim=(-2, -1))  # trace(R_pred^T R_gt)
    cos_full = (trace - 1.0) * 0.5
    if symmetric is not None:
        mask = check_mask(symmetric, "symmetric", R_pred.shape[:-2], R_pred.device)
        y_pred, y_gt = R_pred[..., :, 1], R_gt[..., :, 1]
        cos_y = (y_pred * y_gt).sum(-1) / (
            torch.linalg.vector_norm(y_pred, dim=-1) * torch.linalg.vector_norm(y_gt, dim=-1))
        cos_full = torch.where(mask, cos_y, cos_full)
    return torch.rad2deg(torch.acos(cos_full.clamp(-1.0, 1.0)))


def translation_error_cm(t_pred: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    """Euclidean translation error.

    Args:
        t_pred: (..., 3) metres.
        t_gt: (..., 3) metres, broadcastable with t_pred.

    Returns:
        (...) centimetres.

    Example:
        >>> cm = translation_error_cm(torch.tensor([0.03, 0.0, 1.04]), torch.tensor([0.0, 0.0, 1.0]))
        >>> round(float(cm), 4)
        5.0
    """
    t_pred = check_vectors(t_pred, "t_pred")
    t_gt = check_vectors(t_gt, "t_gt")
    try:
        diff = t_pred - t_gt
    except RuntimeError:
        raise ValueError(
            f"t_pred {tuple(t_pred.shape)} and t_gt {tuple(t_gt.shape)} do not broadcast") from None
    return 100.0 * torch.linalg.vector_norm(diff, dim=-1)


def nocs_pose_errors(RT_pred: torch.Tensor, RT_gt: torch.Tensor, class_ids: object,
                     handle_visibility: object = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation and translation errors of 4x4 poses under the NOCS evaluation rules.

    Args:
        RT_pred: (..., 4, 4) predicted poses [s R | t; 0 0 0 1], t in metres (s may be 1).
        RT_gt: (..., 4, 4) ground-truth poses, broadcastable with RT_pred.
        class_ids: (...) integer class ids 1..6 (or category names) of the ground truth.
        handle_visibility: optional (...) bool/int from the NOCS labels; None means visible.

    Returns:
        deg: (...) rotation error in degrees (y-axis angle for bottle, bowl, can and hidden-handle mugs).
        cm: (...) translation error in centimetres.

    Example:
        A bottle and a camera, both turned by 90 degrees about y and moved by 2 cm:

        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> pred = make_rt(rotation_about_y(torch.tensor(math.pi / 2, dtype=torch.float64)),
        ...                torch.tensor([0.02, 0.0, 1.0], dtype=torch.float64)).expand(2, 4, 4)
        >>> gt = make_rt(torch.eye(3, dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        >>> deg, cm = nocs_pose_errors(pred, gt, class_ids=["bottle", "camera"])
        >>> deg.round(decimals=4).tolist(), cm.round(decimals=4).tolist()
        ([0.0, 90.0], [2.0, 2.0])
    """
    RT_pred = check_pose(RT_pred, "RT_pred")
    RT_gt = check_pose(RT_gt, "RT_gt")
    symmetric = symmetric_about_y_mask(class_ids, handle_visibility, device=RT_pred.device)
    deg = rotation_error_deg(RT_pred[..., :3, :3], RT_gt[..., :3, :3], symmetric=symmetric)
    cm = translation_error_cm(RT_pred[..., :3, 3], RT_gt[..., :3, 3])
    return deg, cm


# ------------------------------------------------------------------------------------------ ADD, ADD-S
def _check_add_inputs(model_points: torch.Tensor, R_pred: torch.Tensor, t_pred: torch.Tensor,
                      R_gt: torch.Tensor, t_gt: torch.Tensor) -> None:
    model_points = check_vectors(model_points, "model_points")
    if model_points.ndim < 2 or model_points.shape[-2] < 1:
        raise ValueError(f"model_points: expected shape (M, 3) with M >= 1, got {tuple(model_points.shape)}")
    for R, name in ((R_pred, "R_pred"), (R_gt, "R_gt")):
        check_matrices(R, name)
    for t, name in ((t_pred, "t_pred"), (t_gt, "t_gt")):
        check_vectors(t, name)


def add(model_points: torch.Tensor, R_pred: torch.Tensor, t_pred: torch.Tensor, R_gt: torch.Tensor,
        t_gt: torch.Tensor) -> torch.Tensor:
    """ADD: mean distance between the model points under the predicted and the true pose.

    Args:
        model_points: (M, 3) (or (..., M, 3)) points in the model frame.
        R_pred, R_gt: (..., 3, 3) rotations.
        t_pred, t_gt: (..., 3) translations, same unit as the model points.

    Returns:
        (...) mean distance, in the unit of the model points.

    Example:
        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> pts = torch.tensor([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]], dtype=torch.float64)
        >>> half_turn = rotation_about_y(torch.tensor(math.pi, dtype=torch.float64))
        >>> zero = torch.zeros(3, dtype=torch.float64)
        >>> add(pts, half_turn, zero, torch.eye(3, dtype=torch.float64), zero).round(decimals=6).tolist()
        0.2
    """
    _check_add_inputs(model_points, R_pred, t_pred, R_gt, t_gt)
    diff = (transform_points(model_points, make_rt(R_pred, t_pred))
            - transform_points(model_points, make_rt(R_gt, t_gt)))
    return torch.linalg.vector_norm(diff, dim=-1).mean(-1)


def add_s(model_points: torch.Tensor, R_pred: torch.Tensor, t_pred: torch.Tensor, R_gt: torch.Tensor,
          t_gt: torch.Tensor, max_chunk_elements: int = 1 << 22) -> torch.Tensor:
    """ADD-S (ADI) for symmetric objects: mean over the ground-truth-posed model points of the distance
    to the closest prediction-posed model point.

    The pairwise distances are computed in chunks of ground-truth points so that at most about
    ``max_chunk_elements`` distances exist at a time (memory O(batch * chunk * M), not O(batch * M^2)).
    Distances are exact differences (no ``|a|^2 + |b|^2 - 2ab`` expansion), so identical poses give 0.

    Args:
        model_points: (M, 3) (or (..., M, 3)) points in the model frame.
        R_pred, R_gt: (..., 3, 3) rotations.
        t_pred, t_gt: (..., 3) translations, same unit as the model points.
        max_chunk_elements: memory budget, in pairwise distances held at once.

    Returns:
        (...) mean closest-point distance, in the unit of the model points; <= ADD.

    Example:
        The half turn maps the two points onto each other, so ADD-S sees no error where ADD sees 0.2:

        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> pts = torch.tensor([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]], dtype=torch.float64)
        >>> half_turn = rotation_about_y(torch.tensor(math.pi, dtype=torch.float64))
        >>> zero = torch.zeros(3, dtype=torch.float64)
        >>> add_s(pts, half_turn, zero, torch.eye(3, dtype=torch.float64), zero).round(decimals=6).tolist()
        0.0
    """
    _check_add_inputs(model_points, R_pred, t_pred, R_gt, t_gt)
    if max_chunk_elements < 1:
        raise ValueError(f"max_chunk_elements: expected >= 1, got {max_chunk_elements}")
    p_pred = transform_points(model_points, make_rt(R_pred, t_pred))
    p_gt = transform_points(model_points, make_rt(R_gt, t_gt))
    p_pred, p_gt = torch.broadcast_tensors(p_pred, p_gt)
    batch, M = p_gt.shape[:-2], p_gt.shape[-2]
    chunk = max(1, max_chunk_elements // max(1, M * math.prod(batch)))
    nearest = []
    for start in range(0, M, chunk):  # a loop over chunks, each one vectorised
        d = torch.cdist(p_gt[..., start:start + chunk, :], p_pred,
                        compute_mode="donot_use_mm_for_euclid_dist")
        nearest.append(d.amin(dim=-1))
    return torch.cat(nearest, dim=-1).mean(-1)
