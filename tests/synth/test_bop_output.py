"""fsnet-synth in the BOP layout (format: bop, fsnet.synth.bop_output): the real conventions, models_info,
geometric consistency of depth, masks and poses in the written files, determinism across workers, resume after
an interruption, overwrite, the user's meshes."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from synth_tiny import tiny, tiny_bop

from fsnet.formats.bop.layout import bbox_xywh
from fsnet.formats.bop.models_info import max_pairwise_distance
from fsnet.formats.bop.ply import write_ply
from fsnet.formats.bop.writer import image_targets
from fsnet.geometry.surface import surface_samples
from fsnet.synth.config import SynthConfig
from fsnet.synth.frame import FrameWorker, library_for
from fsnet.synth.generate import generate_dataset
from fsnet.synth.refusal import DatasetExistsError
from fsnet.synth.shapes import revolve


def tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


def read(path: Path):
    return json.loads(Path(path).read_text(encoding="utf-8"))


def png(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop") / "ref"
    cfg = tiny_bop(root)
    generate_dataset(cfg)
    return root, cfg, tree(root)


def scenes(root: Path, split: str) -> list[Path]:
    return sorted(p for p in (root / split).iterdir() if p.is_dir())


def test_layout_follows_the_bop_conventions(reference):
    root, cfg, files = reference
    assert sorted(p.name for p in root.iterdir()) == ["camera.json", "dataset_card.json", "models", "test",
                                                      "test_targets_bop19.json", "train"]
    cam = read(root / "camera.json")
    K_cfg = cfg.camera.camera().K
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"], cam["width"], cam["height"], cam["depth_scale"]) == (
        K_cfg[0, 0], K_cfg[1, 1], K_cfg[0, 2], K_cfg[1, 2], 160, 120, 1.0)
    assert sorted(p.name for p in (root / "models").iterdir()) == [
        "models_info.json", "obj_000001.ply", "obj_000005.ply", "obj_000010.ply", "obj_000011.ply"]
    targets = []
    for split in ("train", "test"):
        assert [s.name for s in scenes(root, split)] == ["000001", "000002"]
        for scene in scenes(root, split):
            cams, gts, infos = (read(scene / f) for f in ("scene_camera.json", "scene_gt.json",
                                                          "scene_gt_info.json"))
            assert list(cams) == list(gts) == list(infos) == ["0", "1"]  # image ids as strings
            n_gt = None
            for im, gt in gts.items():
                assert np.allclose(np.reshape(cams[im]["cam_K"], (3, 3)), K_cfg) and cams[im]["depth_scale"] == 1.0
                assert len(gt) == len(infos[im]) >= 2  # every object of the scene, aligned by index
                n_gt = n_gt or len(gt)
                assert len(gt) == n_gt  # the same objects in every image of a scene
                for k, (g, info) in enumerate(zip(gt, infos[im], strict=True)):
                    assert g["obj_id"] in (1, 5, 10, 11) and len(g["cam_R_m2c"]) == 9 and len(g["cam_t_m2c"]) == 3
                    R = np.reshape(g["cam_R_m2c"], (3, 3))  # row-major rotation
                    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
                    assert 300.0 < g["cam_t_m2c"][2] < 1500.0  # millimetres
                    vis = png(scene / "mask_visib" / f"{int(im):06d}_{k:06d}.png")
                    full = png(scene / "mask" / f"{int(im):06d}_{k:06d}.png")
                    assert vis.dtype == np.uint8 and set(np.unique(vis)) <= {0, 255}
                    assert not np.any((vis == 255) & (full == 0))  # visible part inside the silhouette
                    assert info["px_count_visib"] == int((vis == 255).sum())
                    assert info["px_count_all"] == int((full == 255).sum())
                    assert list(bbox_xywh(vis == 255)) == info["bbox_visib"]
                    if info["px_count_visib"]:
                        assert info["visib_fract"] == pytest.approx(info["px_count_visib"] / info["px_count_all"])
                    else:
                        assert info["bbox_obj"] == info["bbox_visib"] == [-1, -1, -1, -1]
                depth = png(scene / "depth" / f"{int(im):06d}.png")
                assert depth.dtype == np.uint16 and png(scene / "rgb" / f"{int(im):06d}.png").shape == (120, 160, 3)
                if split == "test":
                    targets += image_targets(int(scene.name), int(im), gt, infos[im], 0.1)
    assert read(root / "test_targets_bop19.json") == targets and targets
    assert not any(name.endswith(".tmp") or "/." in name for name in files)


def test_models_info_holds_diameters_and_the_symmetries(reference):
    root, _, _ = reference
    info = read(root / "models" / "models_info.json")
    assert list(info) == ["1", "5", "10", "11"]
    for obj, entry in info.items():
        mesh = trimesh.load(root / "models" / f"obj_{int(obj):06d}.ply", process=False)
        v = np.asarray(mesh.vertices, dtype=np.float64)
        brute = max(np.linalg.norm(v[i] - v, axis=1).max() for i in range(len(v)))
        assert entry["diameter"] == pytest.approx(brute, rel=1e-12)
        assert [entry[f"min_{a}"] for a in "xyz"] == pytest.approx(v.min(axis=0).tolist())
        assert [entry[f"size_{a}"] for a in "xyz"] == pytest.approx(np.ptp(v, axis=0).tolist())
    assert "symmetries_discrete" not in info["1"] and "symmetries_continuous" not in info["5"]
    assert info["10"]["symmetries_discrete"] == [[-1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0,
                                                  0.0, 0.0, 0.0, 1.0]]
    assert info["11"]["symmetries_continuous"] == [{"axis": [0.0, 1.0, 0.0], "offset": [0.0, 0.0, 0.0]}]
    assert info["10"]["diameter"] == pytest.approx(165.0, abs=1e-3)  # eggbox: LINEMOD's diameter


def test_every_scene_object_is_annotated_and_no_distractor(tmp_path):
    cfg = tiny_bop(tmp_path / "unused", camera={"width": 320, "height": 240}, scene={"objects": (3, 3),
                                                                                    "distractors": (3, 3)})
    worker = FrameWorker(cfg, library_for(cfg))
    seen_distractor = 0
    for scene_id in (1, 2):
        f = worker.frame("train", scene_id, 0)
        scene = worker.scene("train", scene_id)
        assert f.instance_ids == [o.instance_id for o in scene.objects] and len(f.gts) == 3
        assert [g["obj_id"] for g in f.gts] == [worker.library[o.name].object_id for o in scene.objects]
        for k, iid in enumerate(f.instance_ids):
            np.testing.assert_array_equal(f.masks_visib[k], f.rendered.instance == iid)
            assert not np.any(f.masks_visib[k] & ~f.masks[k])
        on_distractor = np.isin(f.rendered.instance, [o.instance_id for o in scene.distractors])
        seen_distractor += int(on_distractor.sum())
        # Distractor pixels belong to no visible mask (a silhouette may pass behind a distractor).
        assert not np.any(on_distractor & np.any(f.masks_visib, axis=0))
    assert seen_distractor > 0


def test_workers_give_byte_identical_files(reference, tmp_path):
    root, cfg, files = reference
    generate_dataset(dataclasses.replace(cfg, root=str(tmp_path / "w2"), workers=2))
    other = tree(tmp_path / "w2")
    assert sorted(other) == sorted(files)
    assert [k for k in files if files[k] != other[k]] == []


def test_depth_masks_and_poses_agree_in_the_files(tmp_path):
    """Without sensor effects, every visible depth pixel back-projects onto the PLY model placed by its
    pose, in depth_scale units; the silhouette box covers the projected model."""
    root = tmp_path / "exact"
    generate_dataset(tiny_bop(root, effects=False, bop={"objects": [1, 5, 10, 11], "depth_scale": 0.1},
                              scene={"objects": (2, 4), "camera_distance_m": (0.3, 0.5)}))
    models = {}
    for ply in (root / "models").glob("obj_*.ply"):
        mesh = trimesh.load(ply, process=False)
        models[int(ply.stem[4:])] = (np.asarray(mesh.vertices, np.float64),
                                     cKDTree(surface_samples(mesh.vertices, mesh.faces, 1.0)))
    checked, truncated = 0, 0
    for split in ("train", "test"):
        for scene in scenes(root, split):
            cams, gts, infos = (read(scene / f) for f in ("scene_camera.json", "scene_gt.json",
                                                          "scene_gt_info.json"))
            for im in gts:
                K = np.reshape(cams[im]["cam_K"], (3, 3))
                assert cams[im]["depth_scale"] == 0.1
                depth_mm = png(scene / "depth" / f"{int(im):06d}.png") * 0.1
                h, w = depth_mm.shape
                for k, (g, info) in enumerate(zip(gts[im], infos[im], strict=True)):
                    R, t = np.reshape(g["cam_R_m2c"], (3, 3)), np.array(g["cam_t_m2c"])
                    verts, surface = models[g["obj_id"]]
                    uvw = (verts @ R.T + t) @ K.T
                    uv = uvw[:, :2] / uvw[:, 2:]
                    x0, y0 = np.floor(uv.min(axis=0)).astype(int)
                    x1, y1 = np.ceil(uv.max(axis=0)).astype(int)
                    if info["px_count_visib"]:  # the whole silhouette's box, also beyond the image
                        bx, by, bw, bh = info["bbox_obj"]
                        assert x0 - 1 <= bx and bx + bw <= x1 + 1 and y0 - 1 <= by and by + bh <= y1 + 1
                        assert bx - x0 <= 2 and x1 - (bx + bw) <= 2 and by - y0 <= 2 and y1 - (by + bh) <= 2
                        truncated += int(bx < 0 or by < 0 or bx + bw >= w or by + bh >= h)
                    vis = png(scene / "mask_visib" / f"{int(im):06d}_{k:06d}.png") == 255
                    v, u = np.nonzero(vis & (depth_mm > 0))
                    if len(u) < 20:
                        continue
                    z = depth_mm[v, u]
                    cam_pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
                    model_pts = (cam_pts - t) @ R  # R^T (X - t)
                    dist, _ = surface.query(model_pts)
                    assert np.percentile(dist, 99) < 1.0 and dist.max() < 3.0, (scene, im, k)
                    checked += 1
    assert checked >= 10 and truncated >= 1  # close views: some objects reach beyond the image


def test_refuses_existing_output_then_overwrites(reference, tmp_path):
    root, cfg, files = reference
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    stale = copy / "train" / "000009" / "rgb" / "000000.png"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"stale")
    with pytest.raises(DatasetExistsError, match="overwrite=true"):
        generate_dataset(dataclasses.replace(cfg, root=str(copy)))
    generate_dataset(dataclasses.replace(cfg, root=str(copy), overwrite=True))
    assert tree(copy) == files


def test_overwrite_never_deletes_a_foreign_bop_folder(reference, tmp_path):
    _, cfg, _ = reference
    foreign = tmp_path / "lm"
    (foreign / "models").mkdir(parents=True)
    (foreign / "models" / "models_info.json").write_text("{}\n")
    with pytest.raises(DatasetExistsError, match="fsnet-synth"):
        generate_dataset(dataclasses.replace(cfg, root=str(foreign), overwrite=True))
    assert (foreign / "models" / "models_info.json").read_text() == "{}\n"


def test_interrupted_run_resumes_to_identical_files(reference, tmp_path, monkeypatch):
    root, cfg, files = reference
    out = tmp_path / "run"
    real_replace = os.replace
    cut = "test/000002/rgb/000001.png"  # the last image: its scene's JSON files list image 0 only

    def replace(src, dst, *args, **kwargs):
        if Path(dst).as_posix().endswith(cut):
            raise KeyboardInterrupt
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(dataclasses.replace(cfg, root=str(out)))
    monkeypatch.setattr(os, "replace", real_replace)

    assert read(out / "dataset_card.json")["complete"] is False
    assert not (out / "test_targets_bop19.json").exists()
    scene = out / "test" / "000002"
    assert list(read(scene / "scene_gt_info.json")) == ["0"]  # image 1 is not listed: incomplete
    for rel in tree(out):  # whatever was written is final
        if rel in files and not rel.endswith(".json"):
            assert tree(out)[rel] == files[rel], rel
    (scene / "rgb" / ".000001.png.4242.deadbeef.tmp").write_bytes(b"partial")
    with pytest.raises(DatasetExistsError, match="seed"):
        generate_dataset(dataclasses.replace(cfg, root=str(out), resume=True, seed=1))
    kept = out / "train" / "000001" / "rgb" / "000000.png"
    before = kept.stat().st_mtime_ns
    generate_dataset(dataclasses.replace(cfg, root=str(out), resume=True))
    assert tree(out) == files
    assert kept.stat().st_mtime_ns == before  # complete images are kept, not rewritten


def test_the_users_meshes_become_the_objects(tmp_path):
    meshes = tmp_path / "meshes"
    box = trimesh.creation.box(extents=(120.0, 60.0, 40.0))  # millimetres, off-centre on purpose
    box.apply_translation([10.0, 30.0, 0.0])
    write_ply(meshes / "obj_000003.ply", box.vertices, box.faces)
    cone = revolve([(0.0, 0.0), (40.0, 0.0), (10.0, 90.0), (0.0, 90.0)], segments=48)
    write_ply(meshes / "obj_000007.ply", cone.vertices, cone.faces)
    (meshes / "notes.txt").write_text("ignored\n")
    root = tmp_path / "own"
    generate_dataset(tiny_bop(root, bop={"models_dir": str(meshes)}, scene={"objects": (2, 3)}))
    info = read(root / "models" / "models_info.json")
    assert list(info) == ["3", "7"]
    assert info["3"]["diameter"] == pytest.approx(np.linalg.norm([120.0, 60.0, 40.0]), rel=1e-6)
    assert [info["3"][f"min_{a}"] for a in "xyz"] == pytest.approx([-60.0, -30.0, -20.0])  # re-centred
    assert len(info["3"]["symmetries_discrete"]) == 3  # a box: three half turns
    assert info["7"]["symmetries_continuous"][0]["axis"] == [0.0, 1.0, 0.0]
    assert info["7"]["diameter"] == pytest.approx(max_pairwise_distance(cone.vertices), rel=1e-6)
    ids = {g["obj_id"] for s in scenes(root, "train") for gt in read(s / "scene_gt.json").values() for g in gt}
    assert ids == {3, 7}


def test_card_and_identity_keep_only_the_formats_keys(reference):
    root, cfg, _ = reference
    card = read(root / "dataset_card.json")
    assert card["complete"] and card["config"] == cfg.identity() and card["config"]["format"] == "bop"
    assert "categories" not in card["config"] and "models" not in card["config"]
    assert "bop" not in tiny(root).identity() and tiny(root).identity()["format"] == "nocs"
    test = card["counts"]["test"]
    assert test["frames"] == 4 and test["scenes"] == 2 and test["objects"] == 4
    targets = read(root / "test_targets_bop19.json")
    assert test["instances_total"] == sum(t["inst_count"] for t in targets)
    assert test["instances"]["obj_000010"] == sum(t["inst_count"] for t in targets if t["obj_id"] == 10)


def test_bop_settings_are_checked():
    for bad in ({"objects": [3]}, {"objects": []}, {"objects": [1, 1]}, {"depth_scale": 0},
                {"min_visib_fract": 1.5}, {"symmetry_tolerance": 0.0}):
        with pytest.raises(ValueError, match="bop"):
            SynthConfig(root="x", format="bop", bop=bad)
    with pytest.raises(ValueError, match="format"):
        SynthConfig(root="x", format="ycb")
    with pytest.raises(ValueError, match="does not exist"):
        SynthConfig(root="x", format="bop", bop={"models_dir": "/nonexistent"}).bop.library()


def test_a_folder_without_object_meshes_is_refused(tmp_path):
    (tmp_path / "mesh.ply").write_bytes(b"not named obj_OOOOOO")
    with pytest.raises(ValueError, match="obj_OOOOOO"):
        SynthConfig(root="x", format="bop", bop={"models_dir": str(tmp_path)}).bop.library()
