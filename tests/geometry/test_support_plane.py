import math

import pytest
import torch

from fsnet.geometry.icp import IcpRefinement
from fsnet.geometry.rotation import axis_angle_to_matrix
from fsnet.geometry.support_plane import off_plane, support_plane


def _table_scene(generator, tilt_deg=20.0):
    """A tilted table plane (600 points, 1 mm noise) with a 6 cm cube standing on it (400 surface points above
    it), and clutter above the table (100 points). Returns points (N, 3), the cube's mask, the plane's unit
    normal and a point on it."""
    axis = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    tilt = axis_angle_to_matrix(axis[None], torch.tensor([math.radians(tilt_deg)], dtype=torch.float64))[0]
    origin = torch.tensor([0.02, -0.01, 0.7], dtype=torch.float64)
    table = torch.rand(600, 3, generator=generator, dtype=torch.float64) * 0.3 - 0.15
    table[:, 1] = 0.001 * torch.randn(600, generator=generator, dtype=torch.float64)
    cube = torch.rand(400, 3, generator=generator, dtype=torch.float64) * 0.06 - 0.03
    face = torch.randint(0, 3, (400,), generator=generator)
    cube[torch.arange(400), face] = torch.where(torch.rand(400, generator=generator) < 0.5, -0.03, 0.03).double()
    cube[:, 1] += 0.03  # standing on the table (y up)
    clutter = torch.rand(100, 3, generator=generator, dtype=torch.float64) * 0.1 + torch.tensor([0.05, 0.03, 0.0])
    local = torch.cat([cube, table, clutter])
    mask = torch.zeros(len(local), dtype=torch.bool)
    mask[:400] = True
    return local @ tilt.T + origin, mask, tilt[:, 1], origin


def test_the_support_plane_is_the_table_under_clutter_and_does_not_depend_on_the_batch():
    g = torch.Generator().manual_seed(0)
    scenes = [_table_scene(g, tilt) for tilt in (0.0, 20.0, -35.0)]
    points = torch.stack([s[0] for s in scenes])
    mask = torch.stack([s[1] for s in scenes])
    normal, offset, found = support_plane(points, ~mask, 0.005)
    assert found.all()
    for i, (_, _, true_normal, origin) in enumerate(scenes):
        assert abs(abs(float(normal[i] @ true_normal)) - 1.0) < 1e-4  # parallel (either sign)
        assert abs(float(normal[i] @ origin + offset[i])) < 0.001  # through the table
    alone = support_plane(points[1:2], ~mask[1:2], 0.005)
    assert torch.allclose(alone[0], normal[1:2]) and torch.allclose(alone[1], offset[1:2])
    empty = torch.zeros_like(mask)
    empty[0, :2] = True  # two background points only: no plane
    _, _, some = support_plane(points, empty, 0.005)
    assert some.tolist() == [False, False, False]


def test_mask_points_on_the_table_are_dropped_and_the_rest_kept():
    g = torch.Generator().manual_seed(1)
    points, mask, true_normal, origin = _table_scene(g)
    height = (points - origin) @ true_normal
    # The segmentation also keeps 80 table points next to the cube and one clutter point.
    kept = mask.clone()
    table = torch.arange(400, 1000)
    kept[table[:80]] = True
    kept[1000] = True
    cleaned = off_plane(points[None], kept[None], 0.005)[0]
    assert not cleaned[table].any()
    assert cleaned[1000]  # clutter above the table stays
    assert torch.equal(cleaned[:400], mask[:400] & (height[:400].abs() > 0.005))  # the cube's bottom edge goes
    assert cleaned[:400].sum() > 280  # all but the face it stands on (a sixth) and the edges next to it


def test_icp_with_the_plane_dropped_fits_the_object_not_the_table():
    g = torch.Generator().manual_seed(2)
    points, mask, _, _ = _table_scene(g)
    model = points[:400].clone()  # the cube's points are its model, placed at the identity
    kept = mask.clone()
    kept[400:600] = True  # a third of the table as well
    R0 = axis_angle_to_matrix(torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64),
                              torch.tensor([math.radians(3.0)], dtype=torch.float64))
    T0 = torch.tensor([[0.003, 0.0, 0.0]], dtype=torch.float64)
    refine = {d: IcpRefinement(iterations=20, plane_distance=d) for d in (0.0, 0.005)}
    errors = {d: float(r(points[None], kept[None], model[None], R0, T0)[1].norm()) for d, r in refine.items()}
    assert errors[0.005] < 0.001 < errors[0.0]
    with pytest.raises(ValueError, match="plane_distance"):
        IcpRefinement(iterations=5, plane_distance=-0.01)
