"""3D IoU of boxes placed by 4x4 transforms: exact oriented-box IoU, axis-aligned IoU, legacy NOCS IoU.

Box i is ``RT_i`` applied to ``box_corners(size_i)`` (``RT`` may carry a scale, ``RT[:3, :3] = s R``).

Modes:
    ``exact``: true volume of the intersection of the two oriented boxes over the union.
    ``aabb``: IoU of the axis-aligned (camera-frame) boxes of the 8 transformed corners.
    ``nocs_legacy``: the IoU function of the NOCS evaluation code, reproduced with its defect (min/max
        taken per corner over x, y, z instead of per axis over the corners). Published tables, FS-Net's
        included, were computed with it; use it only to compare with papers.

The exact mode uses the divergence theorem twice (volume from face areas, face areas from edge
lengths): the intersection polytope P is bounded by the 12 face planes of the two boxes, and with r any
point, h_f the signed distance of plane f from r, and L_fg the length of the edge of P on planes f and g
(meeting at cos_fg = n_f . n_g),

    vol(P) = 1/6 * sum_{edges fg} L_fg * (2 h_f h_g - (h_f^2 + h_g^2) cos_fg) / sin_fg.

Each L_fg is the line of planes f, g clipped by the other slabs (Liang-Barsky): 12 edges of each box
and 36 lines where a face plane of one meets a face plane of the other. That is a fixed-size batched
computation with no polygon bookkeeping. Exactly degenerate configurations (coplanar faces, an edge
lying in a face: identical boxes, axis-aligned boxes) would make a clip undecidable, so box 2 is shrunk
and shifted by ~1.5e-10 of its size (float64), which moves them off the degeneracy; the IoU changes by
about 1e-9. Accuracy (float64, against an independent polytope computation): ~1e-9 in general, down to
~2e-7 when faces of the two boxes are nearly but not exactly parallel (angles around 1e-10 rad), where
the edge where they meet is ill-conditioned.

Speed: the metric's load, 20k pairs each swept in 20 steps, takes about 0.5 s on one CPU core (a box is
unchanged by a half turn about its y axis, so only 10 of the 20 steps are computed in the exact and
aabb modes).
"""

from __future__ import annotations

import math

import torch

from fsnet.geometry.boxes import corner_signs
from fsnet.geometry.checks import check_trailing_shape

MODES: tuple[str, ...] = ("exact", "aabb", "nocs_legacy")
"""Names accepted by ``iou_3d(mode=...)``."""

SYMMETRY_STEPS: int = 20
"""Rotations about the y axis tried for symmetric objects (NOCS: 20 steps of 18 degrees)."""

# Perturbation of box 2 (module docstring), in units of 1e-2 sqrt(eps) of its half-sizes (~1.5e-10 in
# float64): shrink and shift per axis, by distinct irregular factors so that no designed coincidence
# survives. Planes at a sine below eps^0.75 are treated as parallel (their line's term is ~sin size^3).
_SHRINK: tuple[float, float, float] = (1.0, 1.3247, 1.7321)
_SHIFT: tuple[float, float, float] = (0.3183, 0.5772, 0.4142)
# Largest |cos| between normalised columns of RT[:3, :3] accepted by the exact mode.
_ORTHO_TOL: float = 1e-3


def y_rotations(steps: int = SYMMETRY_STEPS, dtype: torch.dtype = torch.float64, device=None) -> torch.Tensor:
    """The 4x4 rotations about y by ``2 pi i / steps``, i = 0..steps-1 (as the NOCS code builds them).

    Returns:
        (steps, 4, 4) tensor.

    Example:
        >>> y_rotations(4)[1].round(decimals=6).tolist()  # a quarter turn
        [[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    """
    theta = torch.tensor([2 * math.pi * i / float(steps) for i in range(steps)], dtype=torch.float64)
    c, s = torch.cos(theta), torch.sin(theta)
    rot = torch.zeros(steps, 4, 4, dtype=torch.float64)
    rot[:, 0, 0], rot[:, 0, 2], rot[:, 1, 1] = c, s, 1.0
    rot[:, 2, 0], rot[:, 2, 2], rot[:, 3, 3] = -s, c, 1.0
    return rot.to(dtype=dtype, device=device)


def _distinct_steps(steps: int) -> int:
    """Sweep steps giving distinct boxes: a half turn about y maps a box onto itself."""
    return steps // 2 if steps % 2 == 0 else steps


# --------------------------------------------------------------------------------------------- corners
def _corner_extents(M: torch.Tensor, t: torch.Tensor, bottom: torch.Tensor, w: torch.Tensor,
                    size: torch.Tensor, legacy: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Max and min of the corners of ``[[M, t], [bottom, w]]`` applied to ``box_corners(size)``.

    Args:
        M: (P, 3, 3), t: (P, 3), bottom: (P, 3), w: (P,) blocks of the 4x4 transforms.
        size: (P, 3) box extents.
        legacy: reduce like the NOCS code: its corners are a 3x8 array and it takes ``amax(axis=0)``,
            i.e. per corner over (x, y, z), giving (P, 8); otherwise per axis over the corners, (P, 3).
    """
    P, half = M.shape[0], 0.5 * size
    signs_t = corner_signs(M.dtype, M.device).T  # (3, 8)
    xyz = ((M * half.unsqueeze(-2)).reshape(P * 3, 3) @ signs_t).reshape(P, 3, 8) + t.unsqueeze(-1)
    hom = (bottom * half) @ signs_t + w.unsqueeze(-1)  # homogeneous w of each corner, divided like NOCS
    xyz = xyz / hom.unsqueeze(-2)
    dim = 1 if legacy else 2
    return xyz.amax(dim), xyz.amin(dim)


def _iou_from_extents(max_1: torch.Tensor, min_1: torch.Tensor, max_2: torch.Tensor,
                      min_2: torch.Tensor) -> torch.Tensor:
    """(P,) IoU of (generalised) boxes given by their max and min vectors (P, D)."""
    extent = torch.minimum(max_1, max_2) - torch.maximum(min_1, min_2)
    inter = torch.where(extent.amin(-1) < 0, torch.zeros_like(extent[:, 0]), extent.prod(-1))
    union = (max_1 - min_1).prod(-1) + (max_2 - min_2).prod(-1) - inter
    # NOCS returns nan (0/0) for a zero union; 0 keeps the max over symmetry steps well defined.
    return torch.where(union > 0, inter / torch.where(union > 0, union, 1.0), torch.zeros_like(union))


def _corner_iou(RT1: torch.Tensor, s1: torch.Tensor, RT2: torch.Tensor, s2: torch.Tensor, sym: torch.Tensor,
                steps: int, legacy: bool, chunk_size: int) -> torch.Tensor:
    """(P,) IoU in the ``aabb`` / ``nocs_legacy`` modes, with the NOCS y sweep where ``sym``."""
    def blocks(RT: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return RT[:, :3, :3], RT[:, :3, 3], RT[:, 3, :3], RT[:, 3, 3]

    max_2, min_2 = _corner_extents(*blocks(RT2), s2, legacy)
    max_1, min_1 = _corner_extents(*blocks(RT1), s1, legacy)
    iou = _iou_from_extents(max_1, min_1, max_2, min_2)
    idx = torch.nonzero(sym).squeeze(-1)
    rot = y_rotations(steps, RT1.dtype, RT1.device)[:, :3, :3]
    if not legacy:  # the legacy IoU depends on the corner order, which a half turn permutes
        rot = rot[:_distinct_steps(steps)]
        steps = rot.shape[0]
    rot_cat = rot.permute(1, 0, 2).reshape(3, steps * 3)  # [j, (i, e)] = Ry_i[j, e]
    for start in range(0, idx.numel(), chunk_size):
        sel = idx[start:start + chunk_size]
        n = sel.numel()
        M, t, bottom, w = blocks(RT1[sel])
        # RT_1 @ Ry_i: the 3x3 block becomes M Ry_i, the bottom row bottom Ry_i; t and w are unchanged.
        Ms = (M.reshape(n * 3, 3) @ rot_cat).reshape(n, 3, steps, 3).transpose(1, 2).reshape(n * steps, 3, 3)
        bottoms = (bottom @ rot_cat).reshape(n * steps, 3)

        def rep(x: torch.Tensor) -> torch.Tensor:
            return x.repeat_interleave(steps, dim=0)

        mx, mn = _corner_extents(Ms, rep(t), bottoms, rep(w), rep(s1[sel]), legacy)
        swept = _iou_from_extents(mx, mn, rep(max_2[sel]), rep(min_2[sel]))
        iou[sel] = swept.reshape(n, steps).amax(-1).clamp(min=0.0)  # NOCS: max_iou starts at 0
    return iou


# ----------------------------------------------------------------------------------------------- exact
def _cyc(x: torch.Tensor, dim: int) -> torch.Tensor:
    """``x`` (size 3 along ``dim``) repeated twice, so that index i + 1, i + 2 (mod 3) are slices 1:4, 2:5."""
    return torch.cat([x, x], dim=dim)


def _edge_terms(r: torch.Tensor, inv_r: torch.Tensor, centre: torch.Tensor, half_m: torch.Tensor,
                half_f: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Volume terms of the 12 edges of a moving box M clipped by an axis-aligned frame box F.

    Edge (e3, s1, s2) of M lies on M's planes (e1, s1) and (e2, s2), (e1, e2) = (e3 + 1, e3 + 2), which
    are perpendicular, so its term is 2 h_1 h_2 L. Along the edge (direction r[e3]), slab k of F keeps
    t in mid -+ rad with mid = -(centre_k + s1 a_e1 r[e1, k] + s2 a_e2 r[e2, k]) / r[e3, k] and
    rad = b_k / |r[e3, k]|; the edge itself spans t in [-a_e3, a_e3].

    Args:
        r: (3, 3, N) [e, k] component k (F frame) of M's unit axis e; ``inv_r`` its guarded reciprocal.
        centre: (3, N) M's centre in F's frame.
        half_m, half_f: (3, N) half-sizes of M and F.
        h: (3, 2, N) [e, s] distance of M's plane (e, s) from the reference point.

    Returns:
        (N,) sum over the 12 edges of 2 h_1 h_2 L.
    """
    n = r.shape[-1]
    q = inv_r.neg()
    x = _cyc(half_m.unsqueeze(1) * r, 0)  # (6, k, N): a_e r[e, k]
    m0 = centre.unsqueeze(0) * q  # (e3, k, N)
    m1 = x[1:4] * q
    m2 = x[2:5] * q
    mid = torch.empty(3, 2, 2, 3, n, dtype=r.dtype, device=r.device)  # (e3, s1, s2, k, N)
    torch.add(m0, m1, out=mid[:, 0, 0])
    torch.sub(m0, m1, out=mid[:, 1, 0])
    mid[:, :, 1] = mid[:, :, 0]
    mid[:, :, 0] += m2.unsqueeze(1)
    mid[:, :, 1] -= m2.unsqueeze(1)
    rad = (half_f.unsqueeze(0) * inv_r.abs())[:, None, None]  # (e3, 1, 1, k, N)
    bound = half_m[:, None, None]
    lo = torch.sub(mid, rad).amax(3)
    hi = mid.add_(rad).amin(3)
    torch.maximum(lo, bound.neg(), out=lo)
    torch.minimum(hi, bound, out=hi)
    length = hi.sub_(lo).clamp_min_(0.0)  # (e3, s1, s2, N)
    hc = _cyc(h, 0)
    return 2.0 * length.mul_(hc[1:4, :, None] * hc[2:5, None, :]).sum((0, 1, 2))


def _intersection_volume(r: torch.Tensor, c: torch.Tensor, a: torch.Tensor, b: torch.Tensor,
                         det: torch.Tensor) -> torch.Tensor:
    """Volume of A ∩ B, in the frame of box B (axis-aligned, centred at 0, half-sizes ``b``).

    Structure-of-arrays layout (batch last) so that every operation runs over contiguous memory; the
    big (36, N) intermediates are updated in place to limit memory traffic.

    Args:
        r: (3, 3, N) [e, k] component k (B frame) of A's unit axis e.
        c: (3, N) A's centre in B's frame.
        a: (3, N) A's half-sizes.
        b: (3, N) B's half-sizes.
        det: (N,) determinant of A's axes in B's frame (+-1).

    Returns:
        (N,) intersection volumes (cube of the length unit).
    """
    dtype, device = r.dtype, r.device
    eps = torch.finfo(dtype).eps
    n = r.shape[-1]

    # Nudge B off exact degeneracies (module docstring); the reference point is B's (new) centre.
    nudge = 1e-2 * math.sqrt(eps)
    b = b * (1.0 - nudge * torch.tensor(_SHRINK, dtype=dtype, device=device))[:, None]
    c = c - nudge * torch.tensor(_SHIFT, dtype=dtype, device=device)[:, None] * b

    # A slab parallel to a line (dv = 0) keeps all or nothing of it: a tiny dv gives +-huge t-bounds.
    tiny = eps * eps
    inv_r = torch.where(r.abs() < tiny, torch.full_like(r, tiny), r).reciprocal_()
    c_a = (r * c.unsqueeze(0)).sum(1)  # (e, N): u_e . c, A's centre along its own axes
    h_a = torch.stack([a + c_a, a - c_a], dim=1)  # (e, s, N): distance of A's plane (e, s) from B's centre

    volume6 = _edge_terms(r, inv_r, c, a, b, h_a)
    # B's edges clipped by A, in A's frame: B's axes are the rows of r, its centre is at -c_a.
    volume6 += _edge_terms(r.transpose(0, 1), inv_r.transpose(0, 1), c_a.neg(), b, a,
                           torch.stack([b, b], dim=1))

    # Mixed lines: A's plane (e, s) meets B's plane (k, sigma) at cos = s sigma r[e, k], in the line
    # p0 = alpha s u_e + beta sigma e_k (+ t (u_e x e_k)), with t in units of 1 / sin so that every sin
    # cancels from the volume term. s alpha = (P_es - sigma b_k r) / sin^2 and sigma beta =
    # (sigma b_k - P_es r) / sin^2, P_es = s a_e + c_a[e]. Shifted indices: k1 = k + 1, e1 = e + 1, ...
    rk, re = _cyc(r, 1), _cyc(r, 0)
    ik, ie = _cyc(inv_r, 1), _cyc(inv_r, 0)
    bc, ac, cc = _cyc(b, 0), _cyc(a, 0), _cyc(c_a, 0)
    sq = rk * rk
    sin2 = sq[:, 1:4] + sq[:, 2:5]  # (e, k): |u_e x e_k|^2 without cancellation
    valid = sin2 > eps ** 1.5  # else (near-)parallel planes: no line, a term of order sin size^3
    inv = torch.where(valid, sin2.reciprocal(), torch.zeros_like(sin2))
    det = det[None, None]
    # Per slab: t-centre = s_alpha * m (B's k1, k2) or s_beta * m + o (A's e1, e2), half-width rad.
    m_b1 = (rk[:, 1:4] * ik[:, 2:5]).neg_()  # -r[e, k1] / r[e, k2]
    m_b2 = rk[:, 2:5] * ik[:, 1:4]
    rad_b1 = bc[1:4].unsqueeze(0) * ik[:, 2:5].abs()
    rad_b2 = bc[2:5].unsqueeze(0) * ik[:, 1:4].abs()
    dm = det * ie[2:5]
    m_a1 = re[1:4] * dm  # det r[e1, k] / r[e2, k]
    o_a1 = (cc[1:4].unsqueeze(1) * dm).neg_()
    dm = det * ie[1:4]
    m_a2 = (re[2:5] * dm).neg_()
    o_a2 = cc[2:5].unsqueeze(1) * dm
    rad_a1 = ac[1:4].unsqueeze(1) * ie[2:5].abs()
    rad_a2 = ac[2:5].unsqueeze(1) * ie[1:4].abs()

    p_es = torch.stack([c_a + a, c_a - a], dim=1)[:, :, None, None]  # (e, s, 1, 1, N)
    bi = b.unsqueeze(0) * inv  # (e, k, N)
    br = bi * r
    s_alpha = torch.empty(3, 2, 3, 2, n, dtype=dtype, device=device)  # (e, s, k, sigma, N)
    s_beta = torch.empty_like(s_alpha)
    pa = p_es * inv[:, None, :, None]
    torch.sub(pa, br[:, None, :, None], out=s_alpha[..., 0:1, :])
    torch.add(pa, br[:, None, :, None], out=s_alpha[..., 1:2, :])
    pb = p_es * (r * inv)[:, None, :, None]
    torch.sub(bi[:, None, :, None], pb, out=s_beta[..., 0:1, :])
    torch.add(bi[:, None, :, None], pb, out=s_beta[..., 1:2, :])
    s_beta[..., 1:2, :].neg_()

    def ex(x: torch.Tensor) -> torch.Tensor:  # (e, k, N) -> (e, 1, k, 1, N)
        return x[:, None, :, None]

    # Intersect the four t-intervals; the big (36, N) buffers are reused in place.
    t = s_alpha * ex(m_b1)
    lo = t - ex(rad_b1)
    hi = t.add_(ex(rad_b1))
    t = torch.mul(s_alpha, ex(m_b2), out=s_alpha)
    tmp = torch.sub(t, ex(rad_b2))
    torch.maximum(lo, tmp, out=lo)
    torch.minimum(hi, t.add_(ex(rad_b2)), out=hi)
    t = torch.addcmul(ex(o_a1), s_beta, ex(m_a1), out=tmp)
    torch.maximum(lo, t - ex(rad_a1), out=lo)
    torch.minimum(hi, t.add_(ex(rad_a1)), out=hi)
    t = torch.addcmul(ex(o_a2), s_beta, ex(m_a2), out=tmp)
    torch.maximum(lo, torch.sub(t, ex(rad_a2), out=s_beta), out=lo)
    torch.minimum(hi, t.add_(ex(rad_a2)), out=hi)
    length = hi.sub_(lo).clamp_min_(0.0)  # (e, s, k, sigma, N)

    # Term L' (2 h_i h_j - (h_i^2 + h_j^2) cos), h_i = h_a[e, s], h_j = b_k, cos = s sigma r[e, k],
    # written without cancellation for near-parallel planes (|cos| -> 1, where L' is large):
    # 2 h_i h_j (1 - |cos|) - cos (h_i - sign(cos) h_j)^2, with 1 - |cos| = sin^2 / (1 + |cos|).
    sign_ss = torch.tensor([1.0, -1.0], dtype=dtype, device=device)
    sign_ss = (sign_ss[:, None] * sign_ss[None, :])[None, :, None, :, None]  # (1, s, 1, sigma, 1): s sigma
    one_minus = sin2 / (1.0 + r.abs())
    hhq = (2.0 * h_a[:, :, None] * (b.unsqueeze(0) * one_minus * valid.to(dtype)).unsqueeze(1)).unsqueeze(3)
    cos = torch.mul(ex(r * valid.to(dtype)), sign_ss, out=s_alpha)  # invalid lines get a zero term
    gap = torch.sub(h_a[:, :, None, None], ex(r.sign() * b.unsqueeze(0)) * sign_ss, out=s_beta)
    term = torch.sub(hhq, gap.square_().mul_(cos), out=tmp)
    volume6 += length.mul_(term).sum((0, 1, 2, 3))
    return volume6 / 6.0


def _gram_schmidt(U: torch.Tensor) -> torch.Tensor:
    """Orthonormalise the columns of (P, 3, 3) matrices, keeping the first column's direction."""
    def unit(v: torch.Tensor) -> torch.Tensor:
        return v * (v * v).sum(-1, keepdim=True).rsqrt()

    x, y, z = U[..., 0], U[..., 1], U[..., 2]
    x = unit(x)
    y = unit(y - (x * y).sum(-1, keepdim=True) * x)
    z = unit(z - (x * z).sum(-1, keepdim=True) * x - (y * z).sum(-1, keepdim=True) * y)
    return torch.stack([x, y, z], dim=-1)


def _decompose(RT: torch.Tensor, size: torch.Tensor, name: str) -> tuple[torch.Tensor, ...]:
    """Oriented box of ``RT`` applied to the corners of ``size``: (U (P,3,3), centre (P,3), half (P,3))."""
    w = RT[:, 3, 3]
    bad_bottom = (RT[:, 3, :3].abs() > 1e-9 * w.abs()[:, None]).any(-1) | (w == 0)
    if bool(bad_bottom.any()):
        raise ValueError(f"{name}: mode 'exact' needs a bottom row (0, 0, 0, w) with w != 0, got "
                         f"{RT[bad_bottom][0, 3].tolist()}")
    M = RT[:, :3, :3] / w[:, None, None]
    t = RT[:, :3, 3] / w[:, None]
    scale = (M * M).sum(-2).sqrt()  # (P, 3) column norms
    if bool((scale <= 0).any()):
        raise ValueError(f"{name}: RT[:3, :3] has a zero column")
    U = M / scale.unsqueeze(-2)
    gram = U.transpose(-1, -2) @ U - torch.eye(3, dtype=U.dtype, device=U.device)
    skew = float(gram.abs().amax()) if gram.numel() else 0.0
    if skew > _ORTHO_TOL:
        raise ValueError(f"{name}: mode 'exact' needs RT[:3, :3] = R diag(s) with orthogonal columns; "
                         f"largest |cos| between columns is {skew:.3g}")
    return _gram_schmidt(U), t, 0.5 * scale * size


def _exact_iou(U1: torch.Tensor, t1: torch.Tensor, h1: torch.Tensor, U2: torch.Tensor, t2: torch.Tensor,
               h2: torch.Tensor, sym: torch.Tensor, steps: int, chunk_size: int) -> torch.Tensor:
    """(P,) exact IoU of oriented boxes (unit axes U (P,3,3), centres t (P,3), half-sizes h (P,3)).

    Where ``sym`` is True box 1 is also turned about its own y axis in ``steps`` steps (max kept).
    """
    dtype, device = U1.dtype, U1.device
    vol1 = 8.0 * h1.prod(-1)
    vol2 = 8.0 * h2.prod(-1)
    inter = torch.zeros(U1.shape[0], dtype=dtype, device=device)
    # Only pairs whose bounding spheres overlap can intersect (the y sweep keeps box 1's sphere).
    def norm(v: torch.Tensor) -> torch.Tensor:
        return (v * v).sum(-1).sqrt()

    near = norm(t1 - t2) < norm(h1) + norm(h2)
    plain = torch.nonzero(near & ~sym).squeeze(-1)
    swept = torch.nonzero(near & sym).squeeze(-1)
    n_plain, n_swept = plain.numel(), swept.numel()
    idx = torch.cat([plain, swept])
    # A in B's frame, batch last: r[e, k, p] = component k of A's axis e; c[k, p] = A's centre.
    U2t = U2[idx].transpose(-1, -2)
    r = (U2t @ U1[idx]).permute(2, 1, 0)  # (e, k, n)
    c = (U2t @ (t1[idx] - t2[idx]).unsqueeze(-1)).squeeze(-1).T
    a, b = h1[idx].T, h2[idx].T
    det = (r[0] * torch.linalg.cross(r[1], r[2], dim=0)).sum(0).sign()
    if n_swept:
        # A box is unchanged by a half turn about its own y axis, so steps i and i + steps / 2 give the
        # same box: only the first half of the sweep is computed.
        rot = y_rotations(steps, dtype, device)[:_distinct_steps(steps), :3, :3]
        steps = rot.shape[0]
        # Axis e of U1 Ry_i is sum_j Ry_i[j, e] U1[:, j]: r_i[e, k] = sum_j Ry_i[j, e] r[j, k].
        rot_t = rot.transpose(1, 2).reshape(steps * 3, 3)  # [(i, e), j]
        rs = (rot_t @ r[..., n_plain:].reshape(3, -1)).reshape(steps * 3, 3, n_swept)  # [(i, e), k, p]
        rs = rs.reshape(steps, 3, 3, n_swept).permute(1, 2, 0, 3).reshape(3, 3, steps * n_swept)

        def rep(x: torch.Tensor) -> torch.Tensor:  # (..., n) -> (..., n_plain + steps * n_swept)
            swept_x = x[..., n_plain:].unsqueeze(-2).expand(*x.shape[:-1], steps, n_swept)
            return torch.cat([x[..., :n_plain], swept_x.reshape(*x.shape[:-1], steps * n_swept)], dim=-1)

        r = torch.cat([r[..., :n_plain], rs], dim=-1)
        c, a, b, det = rep(c), rep(a), rep(b), rep(det)
    volume = torch.empty(r.shape[-1], dtype=dtype, device=device)
    for start in range(0, r.shape[-1], chunk_size):
        sl = slice(start, start + chunk_size)
        volume[sl] = _intersection_volume(r[..., sl].contiguous(), c[:, sl].contiguous(),
                                          a[:, sl].contiguous(), b[:, sl].contiguous(), det[sl])
    inter[plain] = volume[:n_plain]
    if n_swept:
        # vol1, vol2 don't change with the sweep, so the largest intersection gives the largest IoU.
        inter[swept] = volume[n_plain:].reshape(steps, n_swept).amax(0)
    inter = torch.minimum(inter.clamp(min=0.0), torch.minimum(vol1, vol2))
    union = vol1 + vol2 - inter
    return torch.where(union > 0, inter / torch.where(union > 0, union, 1.0), torch.zeros_like(union))


# ---------------------------------------------------------------------------------------------- public
def iou_3d(RT_1, size_1, RT_2, size_2, mode: str = "exact", symmetric=None, *,
           dtype: torch.dtype = torch.float64, chunk_size: int = 2048) -> torch.Tensor:
    """3D IoU of boxes ``RT_i`` applied to ``box_corners(size_i)``.

    Args:
        RT_1: (..., 4, 4) object-to-camera transform of box 1 (rotation block may be ``s R``).
        size_1: (..., 3) extents of box 1 in its object frame (metres before the scale in ``RT_1``).
        RT_2: (..., 4, 4) transform of box 2.
        size_2: (..., 3) extents of box 2.
        mode: one of ``MODES``: ``"exact"`` (default), ``"aabb"`` or ``"nocs_legacy"``.
        symmetric: (...) bool or None. Where True, box 1 is also rotated about its own y axis,
            ``RT_1 @ Ry(2 pi i / 20)`` for i = 0..19, and the largest IoU (at least 0) is kept. In exact
            mode the rotation acts on the decomposed box (same thing unless the scale is per axis).
        dtype: floating dtype of the computation and the result.
        chunk_size: pairs (times symmetry steps) per batch of the exact computation; bounds its memory
            to about 5 kB per pair in float64.

    Returns:
        (...) IoU in [0, 1], ``dtype``; leading dims are the broadcast of the inputs'. A zero union
        gives 0 (the NOCS code would give nan).

    Raises:
        ValueError: unknown mode, wrong shapes, negative or non-finite sizes; in exact mode also a
            transform that is not a similarity (bottom row not (0, 0, 0, w), non-orthogonal columns).

    Example:
        Two equal boxes, one moved by half its x extent, overlap by a third (the legacy IoU is already off):

        >>> from fsnet.geometry import make_rt, rotation_about_y
        >>> size = torch.tensor([0.2, 0.1, 0.4], dtype=torch.float64)
        >>> RT = torch.eye(4, dtype=torch.float64)
        >>> moved = RT.clone()
        >>> moved[0, 3] = 0.1
        >>> [round(float(iou_3d(RT, size, moved, size, mode=m)), 6) for m in MODES]
        [0.333333, 0.333333, 0.315421]

        The legacy defect: a half turn about y leaves a box where it was, yet ``nocs_legacy`` scores it far
        below 1 (here a laptop-sized box 1 m in front of the camera):

        >>> laptop = torch.tensor([0.346, 0.200, 0.335], dtype=torch.float64)
        >>> t = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        >>> a = make_rt(torch.eye(3, dtype=torch.float64), t)
        >>> b = make_rt(rotation_about_y(torch.tensor(math.pi, dtype=torch.float64)), t)
        >>> [round(float(iou_3d(a, laptop, b, laptop, mode=m)), 2) for m in MODES]
        [1.0, 1.0, 0.07]

        With ``symmetric`` a box turned about its y axis matches again (the 20-step sweep):

        >>> c = make_rt(rotation_about_y(torch.tensor(math.pi / 2, dtype=torch.float64)), t)
        >>> round(float(iou_3d(c, size, a, size)), 6), round(float(iou_3d(c, size, a, size, symmetric=True)), 6)
        (0.333333, 1.0)
    """
    if mode not in MODES:
        raise ValueError(f"unknown IoU mode {mode!r}; expected one of {MODES}")
    if not dtype.is_floating_point:
        raise ValueError(f"dtype: expected a floating dtype, got {dtype}")
    if int(chunk_size) < 4:
        raise ValueError(f"chunk_size: expected an int >= 4, got {chunk_size}")
    tensors = {}
    for name, x, trailing in (("RT_1", RT_1, (4, 4)), ("size_1", size_1, (3,)),
                              ("RT_2", RT_2, (4, 4)), ("size_2", size_2, (3,))):
        t = check_trailing_shape(torch.as_tensor(x), trailing, name).to(dtype)
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name}: contains non-finite values")
        tensors[name] = t
    for name in ("size_1", "size_2"):
        if bool((tensors[name] < 0).any()):
            raise ValueError(f"{name}: sizes must be >= 0, got min {float(tensors[name].min())}")
    device = tensors["RT_1"].device
    if symmetric is None:
        sym = torch.zeros((), dtype=torch.bool, device=device)
    else:
        sym = torch.as_tensor(symmetric)
    if sym.dtype != torch.bool:
        raise ValueError(f"symmetric: expected a bool tensor (or None), got dtype {sym.dtype}")
    shapes = [tensors["RT_1"].shape[:-2], tensors["size_1"].shape[:-1], tensors["RT_2"].shape[:-2],
              tensors["size_2"].shape[:-1], sym.shape]
    try:
        batch = torch.broadcast_shapes(*shapes)
    except RuntimeError as err:
        raise ValueError(f"leading dims do not broadcast: {[tuple(s) for s in shapes]}") from err
    RT1 = tensors["RT_1"].expand(*batch, 4, 4).reshape(-1, 4, 4)
    RT2 = tensors["RT_2"].expand(*batch, 4, 4).reshape(-1, 4, 4)
    s1 = tensors["size_1"].expand(*batch, 3).reshape(-1, 3)
    s2 = tensors["size_2"].expand(*batch, 3).reshape(-1, 3)
    sym = sym.to(device).expand(batch).reshape(-1)
    steps = SYMMETRY_STEPS

    if mode == "exact":
        U1, t1, h1 = _decompose(RT1, s1, "RT_1")
        U2, t2, h2 = _decompose(RT2, s2, "RT_2")
        iou = _exact_iou(U1, t1, h1, U2, t2, h2, sym, steps, int(chunk_size))
    else:
        iou = _corner_iou(RT1, s1, RT2, s2, sym, steps, mode == "nocs_legacy", int(chunk_size) // 4)
    return iou.reshape(batch)
