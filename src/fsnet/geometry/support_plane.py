"""The plane an object stands on, found among the points around it (RANSAC), batched over objects.

On a table-top most of the points the segmentation wrongly keeps lie on the table next to the object
(``docs/experiment_log.md``), and a plane is what RANSAC finds reliably: the table is the largest flat patch
among the sphere's background points.
:class:`fsnet.geometry.icp.IcpRefinement` drops the object points on it before fitting (``plane_distance``).
"""

from __future__ import annotations

import torch

PLANE_HYPOTHESES = 128
"""Planes through three background points tried per object: with a table holding half of the background points,
the chance that none is drawn from the table alone is 0.875^128, about 4e-8."""
PLANE_SEED = 0
"""The hypotheses' draws: the same for every call, so a plane depends only on its own row's points."""


def support_plane(points: torch.Tensor, background: torch.Tensor, inlier_distance: float,
                  hypotheses: int = PLANE_HYPOTHESES) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The plane with the most background points within ``inlier_distance`` of it, refitted to those points.

    Args:
        points: (B, N, 3) metres.
        background: (B, N) bool, the points the plane is sought among.
        inlier_distance: metres.
        hypotheses: planes through three background points tried per row (the same draws for every row).

    Returns:
        ``(normal (B, 3) unit, offset (B,), found (B,) bool)``: the plane ``normal . p + offset = 0``; ``found``
        is False for a row with fewer than three background points (its normal and offset are zeros).
    """
    b, n = background.shape
    count = background.sum(dim=1)
    order = (~background).to(torch.uint8).argsort(dim=1, stable=True)  # background points first, in order
    front = points.gather(1, order[..., None].expand(-1, -1, 3))
    draws = torch.rand(hypotheses, 3, generator=torch.Generator().manual_seed(PLANE_SEED), dtype=torch.float64)
    index = (draws.to(points.device)[None] * count[:, None, None]).long().clamp(max=max(n - 1, 0))  # (B, H, 3)
    corners = front.gather(1, index.view(b, -1, 1).expand(-1, -1, 3)).view(b, hypotheses, 3, 3)
    normal = torch.linalg.cross(corners[:, :, 1] - corners[:, :, 0], corners[:, :, 2] - corners[:, :, 0])
    length = normal.norm(dim=-1, keepdim=True)
    normal = normal / length.clamp_min(torch.finfo(points.dtype).tiny)
    offset = -(normal * corners[:, :, 0]).sum(dim=-1)  # (B, H)
    distance = (torch.einsum("bhc,bnc->bhn", normal, points) + offset[..., None]).abs()
    inliers = background[:, None] & (distance <= inlier_distance)  # (B, H, N)
    votes = torch.where(length[..., 0] > 0, inliers.sum(dim=2), -1)
    best = votes.argmax(dim=1)  # ties: the earlier hypothesis
    chosen = inliers[torch.arange(b, device=points.device), best].to(points.dtype)  # (B, N)
    # Least squares through the chosen plane's inliers: the normal is the direction of least spread.
    weight = chosen.sum(dim=1).clamp_min(1.0)
    centre = (chosen[..., None] * points).sum(dim=1) / weight[:, None]
    spread = points - centre[:, None]
    covariance = (chosen[..., None] * spread).transpose(1, 2) @ spread
    refit = torch.linalg.eigh(covariance).eigenvectors[:, :, 0]
    found = count >= 3
    refit = torch.where(found[:, None], refit, torch.zeros_like(refit))
    return refit, torch.where(found, -(refit * centre).sum(dim=1), torch.zeros_like(weight)), found


def off_plane(points: torch.Tensor, mask: torch.Tensor, distance: float) -> torch.Tensor:
    """``mask`` (B, N) without the points within ``distance`` (metres) of the support plane of the points
    outside it (:func:`support_plane`, with the same distance for its inliers); rows without a plane keep
    their mask."""
    normal, offset, found = support_plane(points, ~mask, distance)
    on = ((points * normal[:, None]).sum(dim=-1) + offset[:, None]).abs() <= distance
    return mask & ~(on & found[:, None])
