"""One synthetic frame (fsnet.synth.frame, NOCS labels of fsnet.synth.nocs_output): what is annotated,
visibility thresholds, redrawn views, empty frames, handle visibility."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synth_tiny import tiny

from fsnet.constants import MASK_BACKGROUND
from fsnet.formats.nocs import check_frame, write_frame
from fsnet.synth.frame import FrameWorker
from fsnet.synth.nocs_output import render_frame
from fsnet.synth.scene import SceneConfig, look_at, rest_on_table, sample_scene


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    cfg = tiny(tmp_path_factory.mktemp("w") / "unused", camera={"width": 320, "height": 240},
               scene={"distractors": (3, 3)}, min_visible_px=50)
    return FrameWorker(cfg, cfg.models.library(cfg.categories, cfg.seed))



def test_distractors_and_barely_visible_objects_are_background(worker):
    seen_distractor = 0
    for scene in (1, 2, 3):
        f = worker.frame("train", scene, 0)
        arrangement = worker.scene("train", scene)
        dis_ids = [o.instance_id for o in arrangement.distractors]
        on_distractor = np.isin(f.rendered.instance, dis_ids)
        seen_distractor += int(on_distractor.sum())
        assert np.all(f.mask[on_distractor] == MASK_BACKGROUND)
        assert not any(name.startswith("distractor") for _, _, name in f.meta)
        kept = {iid for iid, px in f.visible_px.items() if px >= worker.cfg.min_visible_px}
        assert set(f.label["instance_ids"].tolist()) == kept == {m[0] for m in f.meta}
        # Mask and render agree pixel for pixel: kept ids keep all their pixels, the rest is background.
        expected = np.where(np.isin(f.rendered.instance, list(kept)), f.rendered.instance, MASK_BACKGROUND)
        np.testing.assert_array_equal(f.mask, expected.astype(np.uint8))
        assert np.all(np.isnan(f.coord_model[f.mask == MASK_BACKGROUND]))
        assert not np.isnan(f.coord_model[f.mask != MASK_BACKGROUND]).any()
    assert seen_distractor > 0



def test_visibility_threshold_drops_objects_consistently(worker):
    f = worker.frame("train", 1, 1)
    px = sorted(v for v in f.visible_px.values() if v > 0)
    assert len(px) >= 2
    threshold = px[len(px) // 2]
    strict = FrameWorker(dataclasses.replace(worker.cfg, min_visible_px=threshold), worker.library)
    g = strict.frame("train", 1, 1)
    kept = {iid for iid, v in f.visible_px.items() if v >= threshold}
    assert set(g.label["instance_ids"].tolist()) == kept and len(kept) < len(px)
    for iid, v in f.visible_px.items():
        if 0 < v < threshold:
            assert not np.any(g.mask == iid) and np.all(g.mask[f.rendered.instance == iid] == MASK_BACKGROUND)



def _frame_without_objects(worker):
    blind = dataclasses.replace(worker.cfg, min_visible_px=10**7, view_tries=3)
    return FrameWorker(blind, worker.library).frame("train", 1, 1)



def test_frame_without_visible_objects_is_empty(worker):
    none = _frame_without_objects(worker)
    assert none.meta == [] and np.all(none.mask == MASK_BACKGROUND) and none.label["bboxes"].shape == (0, 4)
    assert all(len(v) == 0 for v in none.label.values())



def test_views_are_redrawn_until_an_object_shows(worker):
    # Look-at points up to 1 m away from the objects: a single draw often shows none of them.
    scene_cfg = dataclasses.replace(worker.cfg.scene, target_jitter_m=1.0)
    once, retry = (FrameWorker(dataclasses.replace(worker.cfg, scene=scene_cfg, view_tries=n), worker.library)
                   for n in (1, 40))
    tasks = [("train", s, i) for s in (1, 2, 3) for i in range(3)]
    missed = [t for t in tasks if not once.frame(*t).meta]
    assert missed
    assert all(retry.frame(*t).meta for t in missed)



def test_frame_without_visible_objects_can_be_written(worker, tmp_path):
    none = _frame_without_objects(worker)
    written = write_frame(tmp_path / "Real" / "train" / "scene_1" / "0000", none.color_rgb, none.depth_mm,
                          none.mask, none.coord_model, none.meta, none.label)
    assert check_frame(written).problems == []



def test_handle_visibility_follows_the_view(worker):
    mug = worker.library.of_category("mug", "train")[0]
    cfg = SceneConfig(objects=(1, 1), distractors=(0, 0), tilt_prob=0.0, lying_prob=0.0)
    scene = sample_scene([mug], np.random.default_rng(0), cfg)
    obj = scene.objects[0]
    upright = dataclasses.replace(obj, rotation=np.eye(3),  # handle toward table +x
                                  translation=np.array([0.0, rest_on_table(mug.mesh.vertices, obj.scale,
                                                                            np.eye(3)), 0.0]))
    scene = dataclasses.replace(scene, objects=(upright,))
    target = np.array([0.0, 0.04, 0.0])
    results = {}
    for side, azimuth in (("handle side", 90.0), ("profile", 0.0), ("behind", 270.0)):
        a, e = np.radians(azimuth), np.radians(10.0)
        eye = target + 0.5 * np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])
        f = render_frame(worker.cfg, scene, look_at(eye, target), np.random.default_rng(1))
        handle_px = int(((f.rendered.instance == 1) & (f.rendered.face_label == 1)).sum())
        results[side] = (int(f.label["handle_visibility"][0]), handle_px)
    assert results["handle side"][0] == 1 and results["handle side"][1] > 100
    assert results["profile"][0] == 1
    assert results["behind"] == (0, 0)
