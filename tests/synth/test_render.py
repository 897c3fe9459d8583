"""Tests of the numpy rasteriser against trimesh/embree ray casting, a brute-force ray-triangle reference
and hand-computed values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from fsnet.synth.render import (
    BACKGROUND_FACE,
    BACKGROUND_LABEL,
    PLANE_FACE,
    Camera,
    Light,
    PlaneTexture,
    SceneObject,
    TablePlane,
    render,
)

CAM = Camera(fx=148.0, fy=147.5, cx=80.3, cy=59.8, width=160, height=120)


def _pose(euler_xyz: tuple[float, float, float], t: tuple[float, float, float],
          scale: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", euler_xyz).as_matrix() * scale
    T[:3, 3] = t
    return T


def _scene() -> tuple[list[trimesh.Trimesh], list[np.ndarray], TablePlane]:
    """Icosphere, box and cylinder (model frame) with poses, in front of a tilted bounded plane."""
    meshes = [trimesh.creation.icosphere(subdivisions=3, radius=1.0),
              trimesh.creation.box(extents=(0.15, 0.1, 0.12)),
              trimesh.creation.cylinder(radius=0.05, height=0.2, sections=48)]
    poses = [_pose((0.3, 0.2, 0.1), (-0.12, 0.0, 0.8), scale=0.1),
             _pose((0.5, -0.4, 0.2), (0.1, 0.05, 0.7)),
             _pose((1.2, 0.3, 0.0), (0.02, -0.08, 0.9))]
    plane = TablePlane(point=(0.0, 0.1, 1.0), normal=(0.0, -1.0, -0.3), half_extent=(0.6, 0.8),
                       texture=PlaneTexture(kind="checker", period_m=0.05), instance_id=0)
    return meshes, poses, plane


def _objects(meshes, poses, **kwargs) -> list[SceneObject]:
    return [SceneObject.from_trimesh(m, i + 1, p, **kwargs)
            for i, (m, p) in enumerate(zip(meshes, poses, strict=True))]


def _plane_mesh(plane: TablePlane) -> trimesh.Trimesh:
    n, u, p0 = np.asarray(plane.normal), np.asarray(plane.axis_u), np.asarray(plane.point)
    v = np.cross(n, u)
    hu, hv = plane.half_extent
    corners = [p0 + a * hu * u + b * hv * v for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]]
    return trimesh.Trimesh(np.array(corners), [[0, 1, 2], [0, 2, 3]], process=False)


def _raycast(meshes, poses, plane, cam: Camera):
    """First hits of the pixel rays (through integer pixel coordinates): depth, instance (-1 none), points."""
    parts = [m.copy().apply_transform(p) for m, p in zip(meshes, poses, strict=True)] + [_plane_mesh(plane)]
    ids = np.concatenate([np.full(len(m.faces), i + 1) for i, m in enumerate(parts[:-1])]
                         + [np.zeros(2, int)])
    scene = trimesh.util.concatenate(parts)
    dirs = cam.rays().reshape(-1, 3)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    loc, ray_idx, tri_idx = scene.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    depth = np.zeros(len(dirs))
    inst = np.full(len(dirs), -1)
    pts = np.zeros((len(dirs), 3))
    depth[ray_idx], inst[ray_idx], pts[ray_idx] = loc[:, 2], ids[tri_idx], loc
    h, w = cam.height, cam.width
    return depth.reshape(h, w), inst.reshape(h, w), pts.reshape(h, w, 3)


@pytest.fixture(scope="module")
def scene_and_rays():
    meshes, poses, plane = _scene()
    out = render(_objects(meshes, poses), CAM, plane)
    return meshes, poses, plane, out, _raycast(meshes, poses, plane, CAM)


def test_depth_and_instances_match_ray_casting(scene_and_rays):
    meshes, poses, plane, out, (ray_depth, ray_inst, _) = scene_and_rays
    both = (ray_depth > 0) & (out.depth > 0)
    assert both.sum() > 0.5 * both.size
    err = np.abs(ray_depth - out.depth)[both]
    assert np.mean(err < 1e-3) >= 0.999
    assert np.array_equal(out.instance[both], ray_inst[both])
    # Coverage may differ only on silhouette pixels (rays grazing an edge): report and bound the rate.
    inst = out.instance
    edge = np.zeros_like(both)
    edge[:-1] |= inst[:-1] != inst[1:]
    edge[1:] |= inst[:-1] != inst[1:]
    edge[:, :-1] |= inst[:, :-1] != inst[:, 1:]
    edge[:, 1:] |= inst[:, :-1] != inst[:, 1:]
    differ = (ray_depth > 0) != (out.depth > 0)
    assert not np.any(differ & ~edge)
    silhouette_mismatch = differ.sum() / max(edge.sum(), 1)
    print(f"silhouette coverage mismatch: {differ.sum()} of {edge.sum()} silhouette pixels "
          f"({100 * silhouette_mismatch:.2f} %)")
    assert silhouette_mismatch < 0.01
    assert set(np.unique(out.instance)) == {-1, 0, 1, 2, 3}


def test_attributes_are_perspective_correct(scene_and_rays):
    """Model coordinates as attributes equal the inverse-transformed surface point (affine attribute)."""
    meshes, poses, plane, out, (_, ray_inst, ray_pts) = scene_and_rays
    pts = out.depth[..., None].astype(np.float64) * CAM.rays()  # back-projected pixels, camera frame
    for k, pose in enumerate(poses, start=1):
        sel = out.instance == k
        assert sel.sum() > 100
        inv = np.linalg.inv(pose)
        model = pts[sel] @ inv[:3, :3].T + inv[:3, 3]
        np.testing.assert_allclose(out.attributes[sel], model, atol=1e-4)
        # And against the ray caster's hit points where it sees the same object.
        same = sel & (ray_inst == k)
        model_ray = ray_pts[same] @ inv[:3, :3].T + inv[:3, 3]
        assert np.mean(np.abs(out.attributes[same] - model_ray).max(axis=1) < 1e-3) > 0.999
    assert np.all(out.attributes[out.instance <= 0] == 0)
    # Screen-space (affine) interpolation would be visibly wrong on these slanted faces.
    assert out.attributes.shape == (CAM.height, CAM.width, 3) and out.attributes.dtype == np.float32


def _brute_force(tris: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Nearest ray-triangle hit (Moller-Trumbore, float64) for every pixel ray and triangle: depth, face."""
    d = cam.rays().reshape(-1, 1, 3)  # (P, 1, 3), z = 1 so t is the depth
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    pvec = np.cross(d, e2[None])
    det = np.einsum("pfi,fi->pf", pvec, e1)
    inv = 1.0 / det
    tvec = -v0[None]  # origin at 0
    u = np.einsum("pfi,pfi->pf", np.broadcast_to(tvec, pvec.shape), pvec) * inv
    qvec = np.cross(np.broadcast_to(tvec, pvec.shape), e1[None])
    v = np.einsum("pfi,pfi->pf", np.broadcast_to(d, qvec.shape), qvec) * inv
    t = np.einsum("fi,pfi->pf", e2, qvec) * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    face = np.argmin(t, axis=1)
    depth = t[np.arange(len(t)), face]
    face = np.where(np.isfinite(depth), face, -1)
    return np.where(np.isfinite(depth), depth, 0.0).reshape(cam.height, cam.width), face.reshape(cam.height,
                                                                                                  cam.width)


def test_matches_brute_force_ray_triangle_reference():
    cam = Camera(fx=40.0, fy=41.0, cx=24.2, cy=17.7, width=48, height=36)
    rng = np.random.default_rng(3)
    centres = np.column_stack([rng.uniform(-0.5, 0.5, 40), rng.uniform(-0.4, 0.4, 40),
                               rng.uniform(0.8, 2.0, 40)])
    tris = centres[:, None, :] + rng.normal(scale=0.25, size=(40, 3, 3))
    obj = SceneObject(vertices=tris.reshape(-1, 3), faces=np.arange(120).reshape(40, 3), instance_id=7)
    out = render([obj], cam)
    ref_depth, ref_face = _brute_force(tris, cam)
    assert np.array_equal(out.face_index, ref_face)
    np.testing.assert_allclose(out.depth, ref_depth, rtol=1e-6)
    assert np.array_equal(out.instance, np.where(ref_face >= 0, 7, -1))


def test_shared_edges_are_watertight():
    """A grid whose vertices project exactly onto pixel centres: every pixel centre lies on edges or
    vertices of several triangles, and every one of them must be covered."""
    cam = Camera(fx=64.0, fy=64.0, cx=0.0, cy=0.0, width=40, height=30)
    n = 9  # grid vertices every 4 pixels, diagonals through pixel centres
    gx, gy = np.meshgrid(np.arange(n) * 4.0 + 2.0, np.arange(n) * 3.0 + 1.0)
    verts = np.column_stack([gx.ravel() / 64.0, gy.ravel() / 64.0, np.ones(n * n)])  # z = 1: exact projection
    quads = np.array([[r * n + c, r * n + c + 1, (r + 1) * n + c + 1, (r + 1) * n + c]
                      for r in range(n - 1) for c in range(n - 1)])
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    out = render([SceneObject(vertices=verts, faces=faces, instance_id=1)], cam)
    covered = out.instance == 1
    rows, cols = np.nonzero(covered)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (1, 25, 2, 34)
    assert covered[1:26, 2:35].all()
    assert covered.sum() == 25 * 33
    np.testing.assert_allclose(out.depth[covered], 1.0, rtol=1e-7)


def test_back_face_culling_matches_on_closed_meshes(scene_and_rays):
    meshes, poses, plane, out, _ = scene_and_rays
    culled = render(_objects(meshes, poses), CAM, plane, cull_backfaces=True)
    assert np.array_equal(culled.instance, out.instance)
    np.testing.assert_allclose(culled.depth, out.depth, atol=1e-6)
    # Culling really skips faces: inside out, the box shows its far walls from the inside instead.
    box = SceneObject.from_trimesh(meshes[1], 1, poses[1])
    flipped = meshes[1].copy()
    flipped.invert()
    inside = render([SceneObject.from_trimesh(flipped, 1, poses[1])], CAM, cull_backfaces=True)
    front = render([box], CAM)
    assert np.array_equal(inside.mask, front.mask)
    gap = inside.depth[front.mask] - front.depth[front.mask]
    assert gap.min() >= -1e-6 and np.median(gap) > 0.03
    both_sides = render([SceneObject.from_trimesh(flipped, 1, poses[1])], CAM)
    np.testing.assert_array_equal(both_sides.depth, front.depth)


def test_normals_face_camera_and_match_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    centre = np.array([0.01, -0.02, 0.6])
    pose = _pose((0.0, 0.0, 0.0), tuple(centre))
    for smooth, max_err_deg in ((False, 10.0), (True, 2.0)):
        out = render([SceneObject.from_trimesh(sphere, 1, pose, smooth=smooth)], CAM)
        sel = out.mask
        pts = out.depth[sel][:, None].astype(np.float64) * CAM.rays()[sel]
        true_n = (pts - centre) / np.linalg.norm(pts - centre, axis=1, keepdims=True)
        cos = np.clip(np.sum(out.normals[sel] * true_n, axis=1), -1, 1)
        assert np.degrees(np.arccos(cos)).max() < max_err_deg
        assert np.all(np.sum(out.normals[sel] * CAM.rays()[sel], axis=1) < 0)
        np.testing.assert_allclose(np.linalg.norm(out.normals[sel], axis=1), 1.0, atol=1e-5)
        assert np.all(out.normals[~sel] == 0)


def test_face_index_offsets_and_labels(scene_and_rays):
    meshes, poses, _, _, _ = scene_and_rays
    labels = [np.asarray(m.triangles_center[:, 1] > 0, dtype=np.int64) for m in meshes]
    objs = [dataclasses.replace(o, face_labels=lab)
            for o, lab in zip(_objects(meshes, poses), labels, strict=True)]
    out = render(objs, CAM)
    assert np.array_equal(out.face_offsets, np.cumsum([0] + [len(m.faces) for m in meshes]))
    all_labels = np.concatenate(labels)
    for k in range(1, 4):
        sel = out.instance == k
        fi = out.face_index[sel]
        assert np.all((fi >= out.face_offsets[k - 1]) & (fi < out.face_offsets[k]))
        assert np.array_equal(out.face_label[sel], all_labels[fi])
        assert 0 < out.face_label[sel].mean() < 1  # both labels visible
    assert np.all(out.face_index[~out.mask] == BACKGROUND_FACE)
    assert np.all(out.face_label[~out.mask] == BACKGROUND_LABEL)


def test_plane_depth_texture_and_shading_by_hand():
    """Fronto-parallel plane at z = 0.5 with a checker: depth exact, colour = albedo x Lambert."""
    tex = PlaneTexture(kind="checker", color_a=(200.0, 100.0, 50.0), color_b=(20.0, 40.0, 60.0),
                       period_m=0.02)
    plane = TablePlane(point=(0.0, 0.0, 0.5), normal=(0.0, 0.0, 1.0), axis_u=(1.0, 0.0, 0.0), texture=tex,
                       instance_id=9, label=4)
    light = Light(direction=(0.0, 0.6, -0.8), intensity=0.5, ambient=0.2, specular=0.0)
    out = render([], CAM, plane, light)
    np.testing.assert_allclose(out.depth, 0.5, rtol=1e-6)
    assert np.all(out.instance == 9) and np.all(out.face_index == PLANE_FACE) and np.all(out.face_label == 4)
    # Normal flipped to face the camera: (0, 0, -1); Lambert = 0.8.
    np.testing.assert_allclose(out.normals.reshape(-1, 3), [[0.0, 0.0, -1.0]] * out.depth.size)
    pts = 0.5 * CAM.rays()
    a, b = pts[..., 0], np.cross([0.0, 0.0, 1.0], [1.0, 0.0, 0.0])[1] * pts[..., 1]
    parity = (np.floor(a / 0.02) + np.floor(b / 0.02)) % 2
    frac = np.minimum(np.abs(a / 0.02 - np.round(a / 0.02)), np.abs(b / 0.02 - np.round(b / 0.02)))
    inside = frac > 0.01  # away from cell borders
    gain = 0.2 + 0.5 * 0.8
    expect = np.where(parity[..., None] == 0, np.array(tex.color_a), np.array(tex.color_b)) * gain
    assert np.abs(out.color[inside].astype(float) - expect[inside]).max() <= 0.51
    assert inside.mean() > 0.8
    # A plane behind the camera is not drawn.
    behind = TablePlane(point=(0.0, 0.0, -0.5), normal=(0.0, 0.0, 1.0))
    assert not render([], CAM, behind).mask.any()


def test_mesh_shading_by_hand():
    """A face-on triangle: colour = base x (ambient + intensity n.l) + specular at the mirror direction."""
    tri = np.array([[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0]])
    obj = SceneObject(vertices=tri, faces=np.array([[0, 1, 2]]), instance_id=1, color=(100.0, 150.0, 200.0))
    light = Light(direction=(0.0, 0.0, -1.0), intensity=0.6, ambient=0.3, specular=0.0)
    out = render([obj], CAM, light=light)
    expected = np.rint(np.array([100.0, 150.0, 200.0]) * 0.9)
    assert np.all(out.color[out.mask] == expected)
    assert np.all(out.color[~out.mask] == 0)
    # Specular: the pixel looking straight down the optical axis sees the highlight at full strength.
    spec = render([obj], CAM, light=dataclasses.replace(light, specular=0.2, shininess=50.0))
    centre = (int(round(CAM.cy)), int(round(CAM.cx)))
    assert abs(int(spec.color[centre][0]) - (90 + 255 * 0.2 * 0.6)) <= 1


def test_near_plane_drops_whole_triangles():
    tri = np.array([[-0.2, -0.2, 0.03], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0]])
    obj = SceneObject(vertices=tri, faces=np.array([[0, 1, 2]]), instance_id=1)
    assert not render([obj], CAM, near=0.05).mask.any()
    assert render([obj], CAM, near=0.02).mask.any()


def test_deterministic_and_chunking_invariant(scene_and_rays):
    meshes, poses, _, _, _ = scene_and_rays

    def once(max_candidates=1 << 21):
        rng = np.random.default_rng(11)
        plane = TablePlane(point=(0.0, 0.1, 1.0), normal=(0.0, -1.0, -0.3), texture=PlaneTexture.random(rng))
        return render(_objects(meshes, poses), CAM, plane, Light.random(rng), max_candidates=max_candidates)

    a, b, c = once(), once(), once(max_candidates=CAM.width)
    for field in dataclasses.fields(a):
        assert np.array_equal(getattr(a, field.name), getattr(b, field.name)), field.name
        assert np.array_equal(getattr(a, field.name), getattr(c, field.name)), field.name


@pytest.mark.parametrize("kind", ["solid", "checker", "stripes", "noise"])
def test_textures_vary_and_stay_in_range(kind):
    tex = dataclasses.replace(PlaneTexture.random(np.random.default_rng(0)), kind=kind)
    a, b = np.meshgrid(np.linspace(-0.3, 0.3, 50), np.linspace(-0.3, 0.3, 40))
    alb = tex.albedo(a, b)
    assert alb.shape == (40, 50, 3)
    lo = np.minimum(tex.color_a, tex.color_b) - 1e-3
    hi = np.maximum(tex.color_a, tex.color_b) + 1e-3
    assert np.all((alb >= lo) & (alb <= hi))
    assert (np.ptp(alb[..., 0]) == 0) == (kind == "solid")


def test_empty_scene_and_attribute_channels():
    out = render([], CAM, background_id=255, background_color=(1.0, 2.0, 3.0))
    assert not out.mask.any() and np.all(out.instance == 255) and out.attributes.shape == (120, 160, 0)
    assert np.all(out.color == [1, 2, 3])
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    with_attr = SceneObject.from_trimesh(box, 1, _pose((0.2, 0.3, 0.0), (0.05, 0.0, 0.6)))
    without = SceneObject.from_trimesh(box, 2, _pose((0.2, 0.3, 0.0), (-0.08, 0.0, 0.6)),
                                       model_coords_as_attributes=False)
    out = render([with_attr, without], CAM)
    assert np.abs(out.attributes[out.instance == 1]).max() > 0.01
    assert np.all(out.attributes[out.instance == 2] == 0)


def test_validation_errors():
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match=r"vertices: expected shape \(N, 3\)"):
        SceneObject(vertices=np.zeros((4, 2)), faces=np.zeros((1, 3), int), instance_id=1)
    with pytest.raises(ValueError, match="faces: indices must lie in"):
        SceneObject(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 3]]), instance_id=1)
    with pytest.raises(ValueError, match="pose: last row"):
        SceneObject.from_trimesh(box, 1, pose=np.ones((4, 4)))
    with pytest.raises(ValueError, match="attributes: expected"):
        SceneObject(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]), instance_id=1,
                    attributes=np.zeros((2, 3)))
    a = SceneObject.from_trimesh(box, 1, _pose((0, 0, 0), (0, 0, 2)))
    b = dataclasses.replace(a, attributes=np.zeros((len(box.vertices), 2)))
    with pytest.raises(ValueError, match="same number of channels"):
        render([a, b], CAM)
    with pytest.raises(ValueError, match="camera: expected a Camera"):
        render([a], CAM.K)
    with pytest.raises(ValueError, match="near: expected > 0"):
        render([a], CAM, near=0.0)
    with pytest.raises(ValueError, match="max_candidates"):
        render([a], CAM, max_candidates=10)
    with pytest.raises(ValueError, match="normal: expected a non-zero vector"):
        TablePlane(point=(0, 0, 1), normal=(0, 0, 0))
    with pytest.raises(ValueError, match="kind: expected one of"):
        PlaneTexture(kind="wood")
    with pytest.raises(ValueError, match="focal lengths must be > 0"):
        Camera(fx=0.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4)
    with pytest.raises(ValueError, match="missing keys"):
        Camera.from_intrinsics({"fx": 1.0})


def test_nocs_real_camera_from_constants():
    cam = Camera.nocs_real()
    assert (cam.width, cam.height) == (640, 480)
    np.testing.assert_allclose(cam.K, [[591.0125, 0, 322.525], [0, 590.16775, 244.11084], [0, 0, 1]])
    # Pixel centres at integer coordinates: the ray of pixel (row, col) projects back onto (col, row).
    r = cam.rays()[10, 20]
    np.testing.assert_allclose((cam.K @ r)[:2], [20.0, 10.0])


def test_big_triangles_match_the_analytic_plane():
    """The table as two huge triangles (several chunks of candidates) renders like the analytic plane."""
    plane = TablePlane(point=(0.0, 0.1, 1.0), normal=(0.0, -1.0, -0.3), half_extent=(0.6, 0.8))
    mesh = _plane_mesh(plane)
    analytic = render([], CAM, plane)
    for budget in (1 << 21, CAM.width):
        as_mesh = render([SceneObject(vertices=mesh.vertices, faces=mesh.faces, instance_id=0)], CAM,
                         max_candidates=budget)
        inner = analytic.mask & as_mesh.mask
        assert (analytic.mask != as_mesh.mask).sum() <= 2  # rays exactly through the rectangle's border
        np.testing.assert_allclose(as_mesh.depth[inner], analytic.depth[inner], rtol=1e-5)
        np.testing.assert_allclose(as_mesh.normals[inner], analytic.normals[inner], atol=1e-6)


def test_vertices_behind_the_camera_are_dropped_quietly():
    import warnings

    tris = np.array([[-0.2, -0.2, 0.0], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0],  # vertex in the camera plane
                     [-0.2, -0.2, -1.0], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0],  # vertex behind the camera
                     [-0.1, -0.1, 2.0], [0.1, -0.1, 2.0], [0.0, 0.1, 2.0]])
    obj = SceneObject(vertices=tris, faces=np.arange(9).reshape(3, 3), instance_id=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = render([obj], CAM)
    assert set(np.unique(out.face_index)) == {BACKGROUND_FACE, 2}
    np.testing.assert_allclose(out.depth[out.mask], 2.0, rtol=1e-6)
