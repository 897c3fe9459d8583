"""Procedural shapes, shape library, OBJ export and gallery."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fsnet.constants import CATEGORIES
from fsnet.synth.shape_library import ShapeLibrary, export_obj, save_shape_gallery
from fsnet.synth.shapes import (
    CATEGORY_BUILDERS,
    estimate_handle_faces,
    make_model,
    make_shape,
    normalise_mesh,
    revolve,
)

N_SEEDS = 25


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def _raw_vertices(model) -> np.ndarray:
    """Vertices back in builder units (undo the normalisation)."""
    n = model.normalisation
    return np.asarray(model.mesh.vertices) / n.scale + n.centre


def _part_vertices(model, part: str) -> np.ndarray:
    faces = model.mesh.faces[model.face_parts == model.part_names.index(part)]
    return np.asarray(model.mesh.vertices)[np.unique(faces)]


# ------------------------------------------------------------------ primitives and normalisation
def test_revolve_rectangle_is_regular_prism_with_exact_volume():
    r, h, n = 0.3, 2.0, 24
    part = revolve([(0.0, 0.0), (r, 0.0), (r, h), (0.0, h)], segments=n)
    mesh = trimesh.Trimesh(part.vertices, part.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    # Cross-section is a regular n-gon of circumradius r: area n/2 r^2 sin(2 pi / n).
    assert mesh.volume == pytest.approx(0.5 * n * r * r * np.sin(2 * np.pi / n) * h, rel=1e-12)


def test_revolve_rejects_profile_off_axis():
    with pytest.raises(ValueError, match="start and end on the axis"):
        revolve([(0.1, 0.0), (0.3, 0.0), (0.3, 1.0), (0.0, 1.0)])


def test_normalise_mesh_hand_computed():
    m = trimesh.creation.box(extents=(3.0, 4.0, 12.0))
    m.apply_translation((5.0, -2.0, 1.0))
    out, info = normalise_mesh(m)
    assert info.scale == pytest.approx(1.0 / 13.0)
    np.testing.assert_allclose(info.centre, (5.0, -2.0, 1.0), atol=1e-12)
    np.testing.assert_allclose(out.extents, np.array([3.0, 4.0, 12.0]) / 13.0, atol=1e-12)
    np.testing.assert_allclose(out.bounds.sum(0), 0.0, atol=1e-12)
    np.testing.assert_array_equal(out.faces, m.faces)  # face order kept for per-face labels
    np.testing.assert_allclose(m.bounds[0], (3.5, -4.0, -5.0))  # input untouched


def test_normalise_mesh_rejects_degenerate():
    flat = trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False)
    with pytest.raises(ValueError, match="degenerate"):
        normalise_mesh(flat)


# ------------------------------------------------------------------ per-category geometry
@pytest.mark.parametrize("category", CATEGORIES)
def test_category_builds_closed_normalised_meshes(category):
    for seed in range(N_SEEDS):
        model = make_model(category, _rng(seed))
        mesh = model.mesh
        assert mesh.is_watertight, (category, seed)
        assert mesh.is_winding_consistent, (category, seed)
        assert mesh.volume > 0, (category, seed)
        lo, hi = mesh.bounds
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(lo + hi, 0.0, atol=1e-9)
        assert 300 <= len(mesh.faces) <= 4000, len(mesh.faces)
        assert mesh.area_faces.min() > 1e-10  # no degenerate triangles
        # Every part is a closed shell with outward normals on its own.
        for k, name in enumerate(model.part_names):
            sub = trimesh.Trimesh(mesh.vertices, mesh.faces[model.face_parts == k], process=False)
            sub.remove_unreferenced_vertices()
            assert sub.is_watertight and sub.volume > 0, (category, seed, name)
        np.testing.assert_allclose(model.extents, hi - lo)


@pytest.mark.parametrize("category", CATEGORIES)
def test_same_seed_same_shape_different_seed_differs(category):
    a, b = make_shape(category, _rng(11)), make_shape(category, _rng(11))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    ext = np.array([make_shape(category, _rng(s)).extents for s in range(12)])
    # Intra-class variation: normalised proportions (not just scale) spread across instances.
    assert ext.std(axis=0).max() > 0.02, ext.std(axis=0)
    assert len({tuple(np.round(e, 6)) for e in ext}) == len(ext)


def test_unknown_category_and_parameter_are_rejected():
    with pytest.raises(ValueError, match="unknown category 'plate'"):
        make_shape("plate", _rng(0))
    with pytest.raises(ValueError, match=r"unknown laptop parameters \['lid'\]"):
        make_shape("laptop", _rng(0), lid=1.0)
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        make_shape("bottle", 3)


def test_symmetric_categories_are_round_about_y():
    for category in ("bottle", "bowl", "can"):
        ext = make_shape(category, _rng(4)).extents
        assert ext[0] == pytest.approx(ext[2], rel=1e-6)


def test_bowl_and_hollow_mug_are_thin_walled():
    # An open, thin-walled solid fills far less than its convex hull; a solid bowl would be ~0.9.
    for seed in range(5):
        bowl = make_shape("bowl", _rng(seed))
        assert bowl.volume / bowl.convex_hull.volume < 0.4
    mug = make_model("mug", _rng(0), hollow=True)
    body = trimesh.Trimesh(mug.mesh.vertices, mug.mesh.faces[~mug.is_handle], process=False)
    assert body.volume / body.convex_hull.volume < 0.4


def test_laptop_opening_angle_in_range_and_measured_on_screen():
    drawn = [make_model("laptop", _rng(s)).params["opening_deg"] for s in range(N_SEEDS)]
    assert 60.0 <= min(drawn) and max(drawn) <= 130.0
    extents = []
    for angle in (60.0, 95.0, 130.0):
        model = make_model("laptop", _rng(5), opening_deg=angle)
        extents.append(model.extents)
        # The screen's long in-plane direction in yz makes the opening angle with the base's +z.
        yz = _part_vertices(model, "screen")[:, 1:]
        _, _, vt = np.linalg.svd(yz - yz.mean(0), full_matrices=False)
        d = vt[0] * np.sign(vt[0][0])  # pointing up (+y)
        assert np.degrees(np.arctan2(d[0], d[1])) == pytest.approx(angle, abs=0.5)
        # y up is the base's normal: the base is the bottom of the model and thin in y.
        base = _part_vertices(model, "base")
        assert base[:, 1].min() == pytest.approx(model.mesh.bounds[0, 1])
        b_ext = base.max(0) - base.min(0)
        assert b_ext[1] < 0.2 * min(b_ext[0], b_ext[2])
    extents = np.array(extents)
    assert np.abs(np.diff(extents, axis=0)).max(axis=1).min() > 0.02
    with pytest.raises(ValueError, match="opening_deg"):
        make_shape("laptop", _rng(0), opening_deg=190.0)


def test_mug_handle_on_plus_x_and_not_inside_cavity():
    for seed in range(N_SEEDS):
        model = make_model("mug", _rng(seed))
        handle = model.is_handle
        assert 0 < handle.sum() < len(handle)
        raw = _raw_vertices(model)
        hv = raw[np.unique(model.mesh.faces[handle])]
        # Builder frame: body axis is the y axis, so the handle lies entirely at x > 0, centred in z.
        assert hv[:, 0].min() > 0
        assert hv[:, 2].mean() == pytest.approx(0.0, abs=1e-9)
        assert raw[:, 0].argmax() in set(np.unique(model.mesh.faces[handle]).tolist())
        # No handle vertex pokes into the open cavity (inside the inner wall, above the floor).
        p = model.params
        r, h = p["radius"], p["height"] * p["radius"]
        r_in = r + r * p["taper"] * hv[:, 1] / h - p["wall"] * r
        floor = p["bottom"] * r if p["hollow"] else p["fill_level"] * h
        inside = (np.hypot(hv[:, 0], hv[:, 2]) < r_in - 1e-9) & (hv[:, 1] > floor) & (hv[:, 1] < h)
        assert not inside.any(), seed
    heights = [make_model("mug", _rng(s)).params["handle_top"] for s in range(8)]
    assert np.ptp(heights) > 0.05  # the handle's vertical position varies


def test_estimate_handle_faces_matches_generated_handles():
    for seed in range(10):
        model = make_model("mug", _rng(seed))
        est, truth = estimate_handle_faces(model.mesh), model.is_handle
        area = model.mesh.area_faces
        assert area[est & ~truth].sum() == 0  # never marks body faces
        # Faces clearly outside the body radius (builder frame, axis = y) are all found.
        cen = model.mesh.triangles_center / model.normalisation.scale + model.normalisation.centre
        p = model.params
        r_out = p["radius"] * (1 + p["taper"] * cen[:, 1] / (p["height"] * p["radius"]))
        far = truth & (np.hypot(cen[:, 0], cen[:, 2]) > 1.1 * r_out)
        assert far.sum() > 0 and est[far].all()


def test_camera_lens_points_along_plus_z_and_grip_on_minus_x():
    for seed in range(N_SEEDS):
        model = make_model("camera", _rng(seed), has_grip=True)
        lens, body = _part_vertices(model, "lens"), _part_vertices(model, "body")
        assert lens[:, 2].max() == pytest.approx(model.mesh.bounds[1, 2])
        assert lens[:, 2].max() > body[:, 2].max()
        grip = _part_vertices(model, "grip")
        assert grip[:, 0].min() == pytest.approx(body[:, 0].min(), abs=1e-9)
        assert grip[:, 0].mean() < body[:, 0].mean()


# ------------------------------------------------------------------ library
def test_generate_library_names_splits_and_disjoint_draws():
    lib = ShapeLibrary.generate(["bottle", "mug"], n_train_per_category=3, n_test_per_category=2, seed=3)
    assert len(lib) == 10 and lib.categories == ("bottle", "mug")
    assert [m.name for m in lib.of_category("mug", "test")] == ["mug_test_000", "mug_test_001"]
    assert lib["bottle_train_002"].split == "train"
    train, test = lib.split("train"), lib.split("test")
    assert len(train) == 6 and len(test) == 4
    for a in train:
        for b in test:
            assert a.params != b.params
            assert a.mesh.vertices.shape != b.mesh.vertices.shape or not np.allclose(
                a.mesh.vertices, b.mesh.vertices
            )
    # Deterministic, and an instance does not depend on how many others are drawn.
    again = ShapeLibrary.generate(["bottle", "mug"], n_train_per_category=2, n_test_per_category=0, seed=3)
    np.testing.assert_array_equal(again["mug_train_001"].mesh.vertices, lib["mug_train_001"].mesh.vertices)
    other = ShapeLibrary.generate(["mug"], n_train_per_category=1, n_test_per_category=0, seed=4)
    assert other["mug_train_000"].params != lib["mug_train_000"].params


def test_generate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="subset of"):
        ShapeLibrary.generate(["plate"], 1, 1, 0)
    with pytest.raises(ValueError, match="n_train_per_category"):
        ShapeLibrary.generate(["can"], -1, 1, 0)
    with pytest.raises(ValueError, match="must be > 0"):
        ShapeLibrary.generate(["can"], 0, 0, 0)
    with pytest.raises(ValueError, match="seed"):
        ShapeLibrary.generate(["can"], 1, 1, -2)


def test_from_folder_normalises_user_meshes(tmp_path):
    (tmp_path / "bottle").mkdir()
    (tmp_path / "bowl" / "sub").mkdir(parents=True)
    b = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    b.apply_translation((10.0, 3.0, -1.0))
    b.export(tmp_path / "bottle" / "box.ply")
    trimesh.creation.icosphere(subdivisions=2, radius=3.0).export(tmp_path / "bowl" / "sub" / "ball.obj")
    (tmp_path / "bowl" / "sub" / "ball.mtl").write_text("newmtl x\n")  # ignored
    lib = ShapeLibrary.from_folder(tmp_path, split="test")
    assert [m.name for m in lib] == ["bottle_box", "bowl_sub_ball"]
    box_m = lib["bottle_box"]
    np.testing.assert_allclose(box_m.extents, np.array([2.0, 4.0, 6.0]) / np.sqrt(56.0), atol=1e-9)
    np.testing.assert_allclose(box_m.mesh.bounds.sum(0), 0.0, atol=1e-9)
    assert box_m.normalisation.scale == pytest.approx(1.0 / np.sqrt(56.0))
    assert box_m.split == "test" and box_m.category == "bottle" and box_m.source.endswith("box.ply")
    ball = lib["bowl_sub_ball"]
    assert np.linalg.norm(ball.extents) == pytest.approx(1.0)
    np.testing.assert_allclose(ball.extents, ball.extents[0], rtol=1e-6)


def test_from_folder_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        ShapeLibrary.from_folder(tmp_path / "missing")
    with pytest.raises(ValueError, match="no meshes found"):
        ShapeLibrary.from_folder(tmp_path)
    (tmp_path / "can").mkdir()
    with pytest.raises(ValueError, match="holds no .obj/.ply meshes"):
        ShapeLibrary.from_folder(tmp_path)
    (tmp_path / "can" / "broken.ply").write_bytes(b"this is not a mesh\x00\x01")
    with pytest.raises(ValueError, match="broken.ply"):
        ShapeLibrary.from_folder(tmp_path)
    (tmp_path / "plate").mkdir()
    with pytest.raises(ValueError, match="unknown category sub-folder .*plate"):
        ShapeLibrary.from_folder(tmp_path)
    (tmp_path / "plate").rmdir()
    trimesh.creation.box().export(tmp_path / "loose.obj")
    with pytest.raises(ValueError, match="loose.obj"):
        ShapeLibrary.from_folder(tmp_path)


def test_export_obj_round_trip_deterministic_and_user_mug_handle(tmp_path):
    lib = ShapeLibrary.generate(["mug", "laptop"], n_train_per_category=1, n_test_per_category=1, seed=0)
    paths = export_obj(lib, tmp_path / "a")
    assert paths[0] == tmp_path / "a" / "obj_models" / "real_train" / "mug_train_000.obj"
    assert paths[1].parent.name == "real_test"
    for model, path in zip(lib, paths, strict=True):
        loaded = trimesh.load(path, force="mesh", process=False)
        assert len(loaded.faces) == len(model.mesh.faces)
        np.testing.assert_allclose(loaded.extents, model.extents, atol=2e-6)
    again = export_obj(lib, tmp_path / "b")
    assert [p.read_bytes() for p in paths] == [p.read_bytes() for p in again]
    assert not list((tmp_path / "a").rglob("*.tmp"))
    # An exported mug read back as a user mesh gets its handle estimated on +x.
    user = tmp_path / "user" / "mug"
    user.mkdir(parents=True)
    paths[0].rename(user / "mine.obj")
    mug = ShapeLibrary.from_folder(tmp_path / "user")["mug_mine"]
    assert mug.is_handle.any()
    assert mug.mesh.triangles_center[mug.is_handle][:, 0].min() > 0


def test_save_shape_gallery_writes_png(tmp_path):
    lib = ShapeLibrary.generate(["mug", "camera"], n_train_per_category=1, n_test_per_category=0, seed=0)
    out = save_shape_gallery(lib, tmp_path / "g" / "gallery.png", dpi=40)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
    with pytest.raises(ValueError, match="no models"):
        save_shape_gallery([], tmp_path / "empty.png")


def test_builders_cover_all_categories_in_nocs_order():
    assert tuple(CATEGORY_BUILDERS) == CATEGORIES
