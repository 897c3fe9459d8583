import math

import pytest
import torch

from fsnet.geometry.icp import IcpRefinement, icp, inlier_share, rigid_fit
from fsnet.geometry.rotation import axis_angle_to_matrix, geodesic_angle, random_rotation


def _box_surface(size, centre, n, generator):
    """n points on the surface of an axis-aligned box (metres)."""
    size, centre = torch.tensor(size), torch.tensor(centre)
    p = (torch.rand(n, 3, generator=generator, dtype=torch.float64) - 0.5) * size
    face = torch.randint(0, 3, (n,), generator=generator)
    side = torch.randint(0, 2, (n,), generator=generator).double() - 0.5
    p[torch.arange(n), face] = side * size[face]
    return p + centre


def _object(generator):
    """An asymmetric object: a 12 x 6 x 4 cm block with a 4 x 4 x 3 cm bump on one end of its top."""
    return torch.cat([_box_surface((0.12, 0.06, 0.04), (0.0, 0.0, 0.0), 1500, generator),
                      _box_surface((0.04, 0.03, 0.04), (0.04, 0.045, 0.0), 500, generator)])


def _observation(model, R, T, generator, noise=0.0005):
    """The camera-facing half of the placed model with sensor noise, and an object mask (all True)."""
    placed = model @ R.T + T
    front = placed[:, 2] < placed[:, 2].median()
    seen = placed[front]
    return seen + noise * torch.randn(seen.shape, generator=generator, dtype=seen.dtype)


def test_rigid_fit_recovers_a_transform_and_ignores_zero_weights():
    g = torch.Generator().manual_seed(0)
    source = torch.randn(2, 50, 3, generator=g, dtype=torch.float64)
    R = random_rotation(2, generator=g, dtype=torch.float64)
    t = torch.randn(2, 3, generator=g, dtype=torch.float64)
    target = source @ R.transpose(1, 2) + t[:, None]
    weights = torch.ones(2, 50, dtype=torch.float64)
    target[:, :5] += 10.0  # outliers, weighted out
    weights[:, :5] = 0.0
    R_fit, t_fit = rigid_fit(source, target, weights)
    assert torch.allclose(R_fit, R, atol=1e-10) and torch.allclose(t_fit, t, atol=1e-10)
    R_none, t_none = rigid_fit(source, target, torch.zeros(2, 50, dtype=torch.float64))
    assert torch.equal(R_none, torch.eye(3, dtype=torch.float64).expand(2, 3, 3)) and torch.all(t_none == 0)


def test_icp_pulls_a_turned_and_shifted_estimate_onto_the_observation():
    g = torch.Generator().manual_seed(1)
    model = _object(g)
    R_true = random_rotation(1, generator=g, dtype=torch.float64)[0]
    T_true = torch.tensor([0.05, -0.02, 0.7], dtype=torch.float64)
    points = _observation(model, R_true, T_true, g)[None]
    mask = torch.ones(points.shape[:2], dtype=torch.bool)
    R0 = axis_angle_to_matrix(R_true[:, 1], math.radians(15.0)) @ R_true
    T0 = T_true + torch.tensor([0.01, 0.0, -0.01], dtype=torch.float64)
    R, T, residual = icp(points, mask, model[None], R0[None], T0[None], iterations=30)
    assert math.degrees(geodesic_angle(R, R_true[None]).item()) < 1.0
    assert (T[0] - T_true).norm() < 0.002
    assert residual.item() < 0.002
    _, _, start = icp(points, mask, model[None], R0[None], T0[None], iterations=1)
    assert start.item() > residual.item()
    # The compiled nearest-point kernel (float32 on the CPU) and the torch path (distances by a matrix product,
    # which round differently in float32: near-ties may pair otherwise) give the same fit.
    single = [t.float()[None] for t in (points[0], model, R0, T0)]
    fast = icp(single[0], mask, single[1], single[2], single[3], iterations=10, backend="auto")
    plain = icp(single[0], mask, single[1], single[2], single[3], iterations=10, backend="torch")
    assert all(torch.allclose(a, b, atol=1e-3) for a, b in zip(fast, plain, strict=True))


def test_trimming_drops_background_points():
    g = torch.Generator().manual_seed(2)
    model = _object(g)
    R_true = random_rotation(1, generator=g, dtype=torch.float64)[0]
    T_true = torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64)
    seen = _observation(model, R_true, T_true, g)
    clutter = T_true + 0.02 + 0.05 * torch.rand(len(seen) // 5, 3, generator=g, dtype=torch.float64)  # 17 %
    points = torch.cat([seen, clutter])[None]
    mask = torch.ones(points.shape[:2], dtype=torch.bool)
    R0 = axis_angle_to_matrix(R_true[:, 1], math.radians(8.0)) @ R_true
    errors = {}
    for keep in (1.0, 0.8):
        R, T, _ = icp(points, mask, model[None], R0[None], T_true[None], iterations=30, keep_fraction=keep)
        errors[keep] = (T[0] - T_true).norm().item()
    assert errors[0.8] < 0.002 < errors[1.0]


def test_refinement_keeps_the_start_with_the_smallest_residual():
    g = torch.Generator().manual_seed(3)
    model = _object(g)
    R_true = random_rotation(4, generator=g, dtype=torch.float64)
    T_true = torch.tensor([[0.0, 0.0, 0.6]], dtype=torch.float64).expand(4, 3)
    points = torch.stack([_observation(model, R_true[i], T_true[i], g)[:700] for i in range(4)])
    mask = torch.ones(points.shape[:2], dtype=torch.bool)
    # Estimates turned about their y axis by 0, 40, 70 and 100 degrees.
    turns = torch.tensor([0.0, 40.0, 70.0, 100.0], dtype=torch.float64)
    R0 = axis_angle_to_matrix(R_true[:, :, 1], torch.deg2rad(turns)) @ R_true
    models = model[None].expand(4, -1, -1)
    refine = IcpRefinement(iterations=20, yaw_steps=1, yaw_step_deg=60.0)
    R, T = refine(points, mask, models, R0, T_true)
    residuals = []
    for angle in refine.starts():
        start = axis_angle_to_matrix(R0[:, :, 1], angle) @ R0
        residuals.append(icp(points, mask, models, start, T_true, 20)[2])
    best = torch.stack(residuals).argmin(dim=0)
    for i in range(4):
        angle = refine.starts()[int(best[i])]
        start = axis_angle_to_matrix(R0[i : i + 1, :, 1], angle) @ R0[i : i + 1]
        R_i, T_i, _ = icp(points[i : i + 1], mask[i : i + 1], models[i : i + 1], start, T_true[i : i + 1], 20)
        assert torch.allclose(R[i], R_i[0], atol=1e-9) and torch.allclose(T[i], T_i[0], atol=1e-9)
    # Selecting after a few steps: the best start of each object at that point, then the rest of the steps.
    early = IcpRefinement(iterations=20, yaw_steps=1, yaw_step_deg=60.0, select_after=5)
    R_early, T_early = early(points, mask, models, R0, T_true)
    firsts = [icp(points, mask, models, axis_angle_to_matrix(R0[:, :, 1], a) @ R0, T_true, 5) for a in refine.starts()]
    chosen = torch.stack([f[2] for f in firsts]).argmin(dim=0)
    R5 = torch.stack([firsts[int(chosen[i])][0][i] for i in range(4)])
    T5 = torch.stack([firsts[int(chosen[i])][1][i] for i in range(4)])
    R_rest, T_rest, _ = icp(points, mask, models, R5, T5, 15)
    assert torch.allclose(R_early, R_rest, atol=1e-9) and torch.allclose(T_early, T_rest, atol=1e-9)
    # The 70 degree error is beyond one start's reach but within the turned starts'.
    single = IcpRefinement(iterations=20)(points, mask, models, R0, T_true)[0]
    assert math.degrees(geodesic_angle(R[2:3], R_true[2:3]).item()) < 2.0
    assert math.degrees(geodesic_angle(single[2:3], R_true[2:3]).item()) > 10.0


def test_no_iterations_change_nothing_and_bad_settings_are_refused():
    R, T = torch.eye(3)[None], torch.zeros(1, 3)
    points, mask = torch.rand(1, 10, 3), torch.ones(1, 10, dtype=torch.bool)
    R_out, T_out = IcpRefinement(iterations=0)(points, mask, torch.rand(1, 20, 3), R, T)
    assert R_out is R and T_out is T
    with pytest.raises(ValueError, match="keep_fraction"):
        IcpRefinement(iterations=5, keep_fraction=0.0)
    with pytest.raises(ValueError, match="iterations"):
        IcpRefinement(iterations=-1)
    with pytest.raises(ValueError, match="yaw_step_deg"):
        IcpRefinement(iterations=5, yaw_steps=4, yaw_step_deg=50.0)
    with pytest.raises(ValueError, match="yaw_steps"):
        IcpRefinement(iterations=5, yaw_steps=-1)
    with pytest.raises(ValueError, match="select_after"):
        IcpRefinement(iterations=5, select_after=-2)
    starts = IcpRefinement(iterations=5, yaw_steps=2, yaw_step_deg=30.0).starts()
    assert [round(math.degrees(a), 9) for a in starts] == [0.0, 30.0, -30.0, 60.0, -60.0]
    assert len(IcpRefinement(iterations=5, yaw_steps=6, yaw_step_deg=30.0).starts()) == 12  # the full circle


def test_background_points_and_batch_neighbours_do_not_change_a_fit():
    """ICP pairs only object points: interleaving background points, or refining beside an object with more
    points (the batch is padded to the widest row), gives the same pose as the object points alone."""
    g = torch.Generator().manual_seed(4)
    model = _object(g)
    R_true = random_rotation(2, generator=g, dtype=torch.float64)
    T_true = torch.tensor([[0.0, 0.0, 0.6], [0.1, 0.0, 0.7]], dtype=torch.float64)
    seen = [_observation(model, R_true[i], T_true[i], g) for i in range(2)]
    R0 = axis_angle_to_matrix(R_true[:, :, 1], math.radians(20.0)) @ R_true
    refine = IcpRefinement(iterations=15, keep_fraction=0.9, yaw_steps=1, yaw_step_deg=90.0)
    alone = refine(seen[0][None, :600], torch.ones(1, 600, dtype=torch.bool), model[None], R0[:1], T_true[:1])
    # Row 0: the same 600 object points with 400 background points in between; row 1: 900 object points.
    background = T_true[0] + 0.3 * torch.rand(400, 3, generator=g, dtype=torch.float64)
    mask0 = torch.zeros(1000, dtype=torch.bool)
    mask0[torch.randperm(1000, generator=g)[:600]] = True  # object points scattered, in their order
    row0 = torch.empty(1000, 3, dtype=torch.float64)
    row0[mask0], row0[~mask0] = seen[0][:600], background
    row1 = seen[1][:1000] if len(seen[1]) >= 1000 else torch.cat([seen[1], seen[1]])[:1000]
    mask1 = torch.arange(1000) < 900
    points, mask = torch.stack([row0, row1]), torch.stack([mask0, mask1])
    R, T = refine(points, mask, model[None].expand(2, -1, -1), R0, T_true)
    assert torch.allclose(R[:1], alone[0], atol=1e-9) and torch.allclose(T[:1], alone[1], atol=1e-9)
    other = refine(row1[None, :900], torch.ones(1, 900, dtype=torch.bool), model[None], R0[1:], T_true[1:])
    assert torch.allclose(R[1:], other[0], atol=1e-9) and torch.allclose(T[1:], other[1], atol=1e-9)


def test_a_shrinking_gate_keeps_background_points_out_of_the_fit():
    """Background that the mask kept, a few centimetres from the object: trimming 5 % leaves most of it in the
    fit and the pose drifts; a gate shrinking from 5 to 1 cm leaves it out once the model is near the object."""
    g = torch.Generator().manual_seed(5)
    model = _object(g)
    R_true = random_rotation(1, generator=g, dtype=torch.float64)[0]
    T_true = torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64)
    seen = _observation(model, R_true, T_true, g)
    clutter = T_true + torch.tensor([0.0, 0.0, -0.08]) + 0.02 * torch.randn(len(seen) // 5, 3, generator=g,
                                                                           dtype=torch.float64)
    points = torch.cat([seen, clutter])[None]
    mask = torch.ones(points.shape[:2], dtype=torch.bool)
    R0 = axis_angle_to_matrix(R_true[:, 1], math.radians(10.0)) @ R_true
    T0 = T_true + torch.tensor([0.01, 0.0, 0.01], dtype=torch.float64)
    errors = {}
    for gate_start in (0.0, 0.05):
        refine = IcpRefinement(iterations=30, keep_fraction=0.95, gate_start=gate_start, gate_end=0.01)
        _, T = refine(points, mask, model[None], R0[None], T0[None])
        errors[gate_start] = (T[0] - T_true).norm().item()
    assert errors[0.05] < 0.002 < errors[0.0]
    gates = IcpRefinement(iterations=3, gate_start=0.04, gate_end=0.01).gates()
    assert gates == pytest.approx([0.04, 0.02, 0.01])
    assert IcpRefinement(iterations=3).gates() is None
    # Selecting after 10 steps: the best start goes on with the rest of the same schedule.
    staged = IcpRefinement(iterations=30, keep_fraction=0.95, yaw_steps=1, gate_start=0.05, gate_end=0.01,
                           select_after=10)(points, mask, model[None], R0[None], T0[None])
    assert (staged[1][0] - T_true).norm() < 0.002
    with pytest.raises(ValueError, match="gates"):
        IcpRefinement(iterations=5, gate_start=0.05, gate_end=0.0)
    with pytest.raises(ValueError, match="gates"):
        IcpRefinement(iterations=5, gate_start=-0.01)
    with pytest.raises(ValueError, match="one per step"):
        icp(points, mask, model[None], R0[None], T0[None], iterations=3, gates=[0.05, 0.01])


def test_the_inlier_share_picks_the_start_that_a_few_far_points_would_lose():
    """Two fitted starts of one object whose mask holds 10 % background 15 cm off: the true pose leaves 90 % of
    the points on the model, a pose 2 cm off far fewer. Given residuals that favour the wrong pose (as far mask
    points can), the residual picks it and the inlier share picks the true one; equal shares fall back to the
    residual."""
    g = torch.Generator().manual_seed(6)
    model = _object(g)
    R_true = random_rotation(1, generator=g, dtype=torch.float64)[0]
    T_true = torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64)
    seen = (model @ R_true.T + T_true)[:900]
    background = seen[:100] + torch.tensor([0.0, 0.15, 0.0], dtype=torch.float64)
    points = torch.cat([seen, background])[None]
    mask = torch.ones(points.shape[:2], dtype=torch.bool)
    share = inlier_share(points, mask, model[None], R_true[None], T_true[None], 0.005)
    assert share.item() == pytest.approx(0.9, abs=0.01)
    assert inlier_share(points, torch.zeros_like(mask), model[None], R_true[None], T_true[None], 0.005).item() == 0
    # Rows start-major: row 0 the true pose, row 1 the pose 2 cm off.
    R = R_true.expand(2, 3, 3)
    T = torch.stack([T_true, T_true + torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64)])
    residual = torch.tensor([0.004, 0.003], dtype=torch.float64)
    by_residual = IcpRefinement(iterations=1, yaw_steps=1, yaw_step_deg=180.0)
    by_share = IcpRefinement(iterations=1, yaw_steps=1, yaw_step_deg=180.0, inlier_distance=0.005)
    both = dict(points=points.expand(2, -1, -1), mask=mask.expand(2, -1), model_points=model.expand(2, -1, -1))
    assert by_residual.selection_key(**both, R=R, T=T, residual=residual).argmin() == 1
    assert by_share.selection_key(**both, R=R, T=T, residual=residual).argmin() == 0
    same = by_share.selection_key(**both, R=R, T=T_true.expand(2, 3), residual=residual)
    assert same.argmin() == 1 and torch.isfinite(same).all()
    with pytest.raises(ValueError, match="inlier_distance"):
        IcpRefinement(iterations=5, inlier_distance=-0.001)
