import numpy as np
import pytest

from fsnet.geometry.surface import surface_points, surface_samples

TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def test_surface_samples_cover_the_faces():
    pts = surface_samples(TRIANGLE, np.array([[0, 1, 2]]), spacing=0.1)
    rng = np.random.default_rng(0)
    probe = rng.dirichlet(np.ones(3), size=200) @ TRIANGLE
    gaps = np.linalg.norm(probe[:, None] - pts[None], axis=2).min(axis=1)
    assert gaps.max() <= 0.1 / np.sqrt(3) + 1e-9
    assert surface_samples(TRIANGLE, np.array([[0, 1, 2]]), 0.1).tobytes() == pts.tobytes()  # deterministic


def test_surface_points_spread_by_area_not_by_vertices():
    # Two squares side by side in the plane z = 0: a 1 x 1 one of 2 triangles and a 3 x 1 one cut into 24 thin
    # triangles. By area the big one holds 3/4 of the points, though it has most of the vertices and faces.
    small = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    xs = np.linspace(1.0, 4.0, 13)
    big = np.array([[x, y, 0.0] for x in xs for y in (0.0, 1.0)])
    vertices = np.concatenate([small, big])
    faces = [[0, 1, 2], [0, 2, 3]]
    for k in range(12):
        a, b, c, d = 4 + 2 * k, 4 + 2 * k + 2, 4 + 2 * k + 3, 4 + 2 * k + 1
        faces += [[a, b, c], [a, c, d]]
    pts = surface_points(vertices, np.array(faces), count=4000, seed=3)
    assert pts.shape == (4000, 3) and np.all(pts[:, 2] == 0)
    assert np.mean(pts[:, 0] > 1.0) == pytest.approx(0.75, abs=0.03)
    again = surface_points(vertices, np.array(faces), count=4000, seed=3)
    assert again.tobytes() == pts.tobytes()
    assert surface_points(vertices, np.array(faces), count=4000, seed=4).tobytes() != pts.tobytes()


def test_surface_points_refuse_a_mesh_without_area():
    line = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    with pytest.raises(ValueError, match="no surface"):
        surface_points(line, np.array([[0, 1, 2]]), count=10)
    with pytest.raises(ValueError, match="count"):
        surface_points(TRIANGLE, np.array([[0, 1, 2]]), count=0)
