"""Pose refinement by ICP against an object's model, for instance-level data (the model of every object known).

FS-Net's poses come from the network alone. On instance-level data the object's own model is known, so the
estimate can be pulled onto the observed points: point-to-point ICP from the segmented object points to the
model's surface, batched over objects. Objects stand on a table, so the network's up (green) axis is reliable
and its error is mostly a turn about it; :class:`IcpRefinement` therefore starts ICP from the estimate and from
turns of it about its own y axis (``yaw_steps`` each way, ``yaw_step_deg`` apart) and keeps the start whose fit
leaves the smallest mean distance, or the most object points within ``inlier_distance`` of the model. A distance
gate that shrinks over the steps (``gate_start`` to ``gate_end``) keeps the background points a poor segmentation
lets through out of the fit once the model is near them.
``docs/design_decisions.md`` says why, ``docs/experiment_log.md`` what each setting measured.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from fsnet.geometry.rotation import axis_angle_to_matrix
from fsnet.ops.nearest import nearest_index


def rigid_fit(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation and translation that best map ``source`` onto ``target`` in the weighted least-squares sense
    (Kabsch, with the reflection case excluded): ``argmin sum_i w_i |R s_i + t - p_i|^2``.

    Args:
        source, target: (B, N, 3) corresponding points.
        weights: (B, N) non-negative; a row of zeros gives the identity.

    Returns:
        ``(R (B, 3, 3), t (B, 3))``.
    """
    w = weights.to(source.dtype)[..., None]
    total = w.sum(dim=1).clamp_min(torch.finfo(source.dtype).tiny)
    source_mean = (w * source).sum(dim=1) / total
    target_mean = (w * target).sum(dim=1) / total
    covariance = ((source - source_mean[:, None]) * w).transpose(1, 2) @ (target - target_mean[:, None])
    U, _, Vh = torch.linalg.svd(covariance)
    V, Ut = Vh.transpose(1, 2), U.transpose(1, 2)
    flip = torch.ones(len(source), 3, dtype=source.dtype, device=source.device)
    flip[:, 2] = torch.sign(torch.det(V @ Ut))
    R = V @ torch.diag_embed(flip) @ Ut
    empty = weights.sum(dim=1) == 0
    R = torch.where(empty[:, None, None], torch.eye(3, dtype=R.dtype, device=R.device), R)
    t = target_mean - (R @ source_mean[..., None])[..., 0]
    return R, torch.where(empty[:, None], torch.zeros_like(t), t)


def check_keep_fraction(keep_fraction: float) -> None:
    """ValueError unless ``keep_fraction`` is a share in (0, 1]."""
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"icp keep_fraction: expected a share in (0, 1], got {keep_fraction}")


def object_points_first(points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The object points of every row moved to the front (in their order) and the columns that hold none in any
    row dropped: ICP pairs only object points, so the sphere's background points need not cost anything.

    Args:
        points: (B, N, 3).
        mask: (B, N) bool, the object points.

    Returns:
        ``(points (B, W, 3), mask (B, W))`` with W the largest row count (at least 1).
    """
    width = max(int(mask.sum(dim=1).max()), 1) if len(mask) else 1
    order = mask.to(torch.uint8).argsort(dim=1, descending=True, stable=True)[:, :width]
    return points.gather(1, order[..., None].expand(-1, -1, 3)), mask.gather(1, order)


def nearest_on_model(points: torch.Tensor, model_points: torch.Tensor, R: torch.Tensor, T: torch.Tensor,
                     backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
    """For every observed point the nearest point of its object's model placed at ``(R, T)``, and their distance.

    Args: as :func:`icp`'s.

    Returns:
        ``(matched (B, N, 3), distance (B, N))``, camera frame, metres.
    """
    placed = model_points @ R.transpose(1, 2) + T[:, None]
    # The compiled nearest-point kernel where it runs: no (B, N, S) distance matrix.
    matched = placed.gather(1, nearest_index(points, placed, backend)[..., None].expand(-1, -1, 3))
    return matched, (points - matched).norm(dim=-1)


def icp(points: torch.Tensor, mask: torch.Tensor, model_points: torch.Tensor, R: torch.Tensor, T: torch.Tensor,
        iterations: int, keep_fraction: float = 1.0, gates: Sequence[float] | None = None,
        backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Point-to-point ICP of the model onto the observed points, every object of the batch at once.

    Each iteration pairs every observed object point with the nearest model point under the current pose, keeps
    the ``keep_fraction`` closest pairs of the object (trimmed ICP: segmentation errors and sensor outliers go),
    leaves out those farther apart than the step's gate, and composes the pose with the rigid fit of those pairs.
    The observed side is the one that is partial, so the pairs go from observed points to the model and never
    the other way.

    Args:
        points: (B, N, 3) observed points, camera frame, metres.
        mask: (B, N) bool, the object points (a row without any keeps its pose).
        model_points: (B, S, 3) points on each object's model surface, model frame, metres.
        R, T: (B, 3, 3), (B, 3) metres, the starting model-to-camera pose.
        iterations: ICP steps.
        keep_fraction: share of each object's pairs used per step, in (0, 1].
        gates: per step the largest pair distance fitted (metres; ``iterations`` values), or None: no gate.
        backend: how the nearest model points are found (:func:`fsnet.ops.nearest.nearest_index`).

    Returns:
        ``(R, T, residual)``: the refined pose and (B,) the mean distance of the kept pairs at the last step
        (metres; inf for a row without object points). The residual ignores the gate, so that starts whose
        gates kept different pairs compare on the same trimmed share.
    """
    check_keep_fraction(keep_fraction)
    if gates is not None and len(gates) != iterations:
        raise ValueError(f"icp: expected {iterations} gates, one per step, got {len(gates)}")
    points, mask = object_points_first(points, mask)
    inf = torch.tensor(float("inf"), dtype=points.dtype, device=points.device)
    count = mask.sum(dim=1)
    keep = (count.to(points.dtype) * keep_fraction).ceil().long().clamp(min=1)
    residual = torch.full((len(points),), float("inf"), dtype=points.dtype, device=points.device)
    for step in range(iterations):
        matched, distance = nearest_on_model(points, model_points, R, T, backend)
        distance = torch.where(mask, distance, inf)
        cut = distance.sort(dim=1).values.gather(1, (keep - 1).clamp(max=points.shape[1] - 1)[:, None])
        trimmed = mask & (distance <= cut)
        pairs = trimmed if gates is None else trimmed & (distance <= gates[step])
        dR, dt = rigid_fit(matched, points, pairs)
        R, T = dR @ R, (dR @ T[..., None])[..., 0] + dt
        kept = trimmed.sum(dim=1)
        residual = torch.where(trimmed, distance, torch.zeros_like(distance)).sum(dim=1) / kept.clamp(min=1)
        residual = torch.where(kept > 0, residual, inf)
    return R, T, residual


def inlier_share(points: torch.Tensor, mask: torch.Tensor, model_points: torch.Tensor, R: torch.Tensor,
                 T: torch.Tensor, distance: float, backend: str = "auto") -> torch.Tensor:
    """The share of each object's observed points that lie within ``distance`` of its model placed at ``(R, T)``.

    Args:
        points, mask, model_points, R, T, backend: as :func:`icp`'s.
        distance: metres.

    Returns:
        (B,) in [0, 1]; 0 for a row without object points.
    """
    near = mask & (nearest_on_model(points, model_points, R, T, backend)[1] <= distance)
    return near.sum(dim=1).to(points.dtype) / mask.sum(dim=1).clamp(min=1).to(points.dtype)


@dataclass(frozen=True)
class IcpRefinement:
    """ICP from the estimate and from turns of it about its own y (green) axis; the start whose fit ends with
    the smallest residual (:func:`icp`), or with the largest :func:`inlier_share`, wins.

    Args:
        iterations: ICP steps per start (0: no refinement, FS-Net's poses as they are).
        keep_fraction: share of the pairs kept per step (trimmed ICP).
        yaw_steps: also start from the estimate turned about its y axis by ``k * yaw_step_deg``, k = +-1 ..
            +-yaw_steps (0: the estimate alone; 2 with 30 degrees: 0, +-30, +-60).
        yaw_step_deg: the angle between neighbouring starts.
        select_after: with several starts, run each this many steps, then only each object's best start for the
            rest of ``iterations`` (0: every start runs them all). Cheaper, but an early residual picks the
            wrong start more often.
        gate_start, gate_end: leave the pairs farther apart than a gate out of each step's fit, the gate
            shrinking geometrically from ``gate_start`` at the first step to ``gate_end`` at the last (metres;
            ``gate_start`` 0: no gate). Far background points then stop pulling the model once it is near the
            object, while the first steps can still move it by centimetres.
        inlier_distance: with several starts keep the one whose fit leaves the largest share of the object
            points within this distance of the model (metres; ties: the smaller residual), not the one with the
            smallest mean distance (0). The mean lets a few far points, which a poor mask holds whatever the
            pose, outweigh a better fit of the rest.
    """

    iterations: int = 0
    keep_fraction: float = 1.0
    yaw_steps: int = 0
    yaw_step_deg: float = 30.0
    select_after: int = 0
    gate_start: float = 0.0
    gate_end: float = 0.01
    inlier_distance: float = 0.0

    def __post_init__(self) -> None:
        if self.iterations < 0:
            raise ValueError(f"icp iterations: expected a count >= 0, got {self.iterations}")
        check_keep_fraction(self.keep_fraction)
        if self.select_after < 0:
            raise ValueError(f"icp select_after: expected a count >= 0, got {self.select_after}")
        if self.gate_start < 0.0 or (self.gate_start > 0.0 and not self.gate_end > 0.0):
            raise ValueError(f"icp gates: expected gate_start 0 (off) or > 0 with gate_end > 0 (metres), got "
                             f"{self.gate_start} and {self.gate_end}")
        if self.inlier_distance < 0.0:
            raise ValueError(f"icp inlier_distance: expected metres >= 0 (0: the smallest residual), got "
                             f"{self.inlier_distance}")
        if self.yaw_steps < 0:
            raise ValueError(f"icp yaw_steps: expected a count >= 0, got {self.yaw_steps}")
        if self.yaw_steps and not 0.0 < self.yaw_steps * self.yaw_step_deg <= 180.0:
            raise ValueError(f"icp yaw_step_deg: the farthest start ({self.yaw_steps} x {self.yaw_step_deg} "
                             "degrees) must lie in (0, 180]")

    @property
    def enabled(self) -> bool:
        return self.iterations > 0

    def gates(self) -> list[float] | None:
        """The gate of every step (metres), or None without one."""
        if self.gate_start == 0.0:
            return None
        ratio = self.gate_end / self.gate_start
        return [self.gate_start * ratio ** (i / max(self.iterations - 1, 1)) for i in range(self.iterations)]

    def selection_key(self, points: torch.Tensor, mask: torch.Tensor, model_points: torch.Tensor, R: torch.Tensor,
                      T: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
        """(K * B,) what each object's fitted starts are ranked by, the smallest winning: the residual; with
        ``inlier_distance`` the residual of the starts with the object's largest inlier share and inf for the
        others. Rows start-major as in :meth:`__call__`; arguments as :func:`icp`'s, ``residual`` its output."""
        if self.inlier_distance == 0.0:
            return residual
        k = len(self.starts())
        share = inlier_share(points, mask, model_points, R, T, self.inlier_distance).view(k, -1)
        best = (share == share.max(dim=0).values).view(-1)
        return torch.where(best, residual, torch.full_like(residual, float("inf")))

    def starts(self) -> tuple[float, ...]:
        """The turns about y (radians) ICP starts from."""
        turns = [0.0]
        for k in range(1, self.yaw_steps + 1):
            angle = math.radians(k * self.yaw_step_deg)
            turns += [angle] if k * self.yaw_step_deg == 180.0 else [angle, -angle]  # a half turn is one start
        return tuple(turns)

    def __call__(self, points: torch.Tensor, mask: torch.Tensor, model_points: torch.Tensor, R: torch.Tensor,
                 T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The refined ``(R (B, 3, 3), T (B, 3))``; arguments as :func:`icp`'s."""
        if not self.enabled or len(points) == 0:
            return R, T
        points, mask = object_points_first(points, mask)
        starts = self.starts()
        first = self.iterations
        if len(starts) > 1 and 0 < self.select_after < self.iterations:
            first = self.select_after
        # Every start of every object in one batch, start-major: row k * B + i is object i's start k.
        k, b = len(starts), len(points)
        angles = torch.tensor(starts, dtype=R.dtype, device=R.device).repeat_interleave(b)
        turned = axis_angle_to_matrix(R[:, :, 1].repeat(k, 1), angles) @ R.repeat(k, 1, 1)
        gates = self.gates()
        every = {"points": points.repeat(k, 1, 1), "mask": mask.repeat(k, 1),
                 "model_points": model_points.repeat(k, 1, 1)}
        R_k, T_k, residual = icp(**every, R=turned, T=T.repeat(k, 1), iterations=first,
                                 keep_fraction=self.keep_fraction, gates=None if gates is None else gates[:first])
        key = self.selection_key(**every, R=R_k, T=T_k, residual=residual).view(k, b)
        best = key.argmin(dim=0) * b + torch.arange(b, device=R.device)  # ties: the earlier start
        best_R, best_T = R_k[best], T_k[best]
        if first < self.iterations:
            best_R, best_T, _ = icp(points, mask, model_points, best_R, best_T, self.iterations - first,
                                    self.keep_fraction, None if gates is None else gates[first:])
        return best_R, best_T
