"""Reading NOCS-format result files (fsnet.formats.nocs_results): files, folders, JSON and pickles."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from fsnet.formats.nocs_results import find_result_files, iter_images, load_result_file


def test_folders_are_searched_recursively_sorted_and_filtered(tmp_path):
    (tmp_path / "r" / "b").mkdir(parents=True)
    for name in ("r/b/2.pkl", "r/1.JSON", "r/a.pickle", "r/notes.txt"):
        (tmp_path / name).write_bytes(b"")
    single = tmp_path / "x.json"
    single.write_text("{}")
    assert find_result_files([tmp_path / "r", single]) == [
        tmp_path / "r" / "1.JSON", tmp_path / "r" / "a.pickle", tmp_path / "r" / "b" / "2.pkl", single]
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"empty: folder holds no result files \(\.pkl, \.pickle, \.json\)"):
        find_result_files([tmp_path / "empty"])
    with pytest.raises(ValueError, match="nope: no such file or folder"):
        find_result_files([tmp_path / "nope"])


def test_json_holds_one_image_or_a_list_and_pickles_one_image(tmp_path):
    (tmp_path / "one.json").write_text(json.dumps({"gt_class_ids": [1]}))
    (tmp_path / "two.json").write_text(json.dumps([{"gt_class_ids": [1]}, {"gt_class_ids": [2, 3]}]))
    (tmp_path / "img.pkl").write_bytes(pickle.dumps({"pred_scores": np.array([0.5])}, protocol=2))
    assert load_result_file(tmp_path / "one.json") == [{"gt_class_ids": [1]}]
    files = [tmp_path / "two.json", tmp_path / "img.pkl"]
    got = list(iter_images(files))
    assert [where for where, _ in got] == [f"{files[0]}: image 0", f"{files[0]}: image 1", f"{files[1]}: image 0"]
    np.testing.assert_array_equal(got[2][1]["pred_scores"], [0.5])
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"bad\.json: expected a per-image dict or a list of them, got list"):
        load_result_file(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{oops")
    with pytest.raises(ValueError, match=r"broken\.json: unreadable JSON"):
        load_result_file(tmp_path / "broken.json")


def _decompose(rt: np.ndarray, scales: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, t, metric size) of poses in either NOCS convention."""
    s = np.cbrt(np.linalg.det(rt[:, :3, :3]))
    return rt[:, :3, :3] / s[:, None, None], rt[:, :3, 3], scales * s[:, None]


def test_written_results_score_as_the_poses_they_were_made_from(tmp_path):
    from fsnet.cli.score import main as score_main
    from fsnet.formats.nocs_results import (
        RESULT_KEYS,
        result_file_name,
        result_image,
        scaled_poses,
        write_result_file,
    )
    from fsnet.metrics.metrics_document import metrics_document, score_images
    from random_results import random_nocs_results

    images = random_nocs_results(8, seed=3)
    plain = []  # the same poses as [R | t] with metric sizes: the other convention
    for k, im in enumerate(images):
        parts = {}
        for prefix in ("gt_", "pred_"):
            R, t, size = _decompose(im[prefix + "RTs"], im[prefix + "scales"])
            n = len(R)
            parts[prefix] = {"class_ids": im[prefix + "class_ids"], "bboxes": np.tile([1, 2, 30, 40], (n, 1)),
                             "R": R, "t": t, "size": size}
        parts["gt_"]["handle_visibility"] = im["gt_handle_visibility"]
        parts["pred_"]["scores"] = im["pred_scores"]
        written = result_image(f"Real/test/scene_1/{k:04d}", parts["gt_"], parts["pred_"])
        assert tuple(written) == RESULT_KEYS and written["pred_bboxes"].dtype == np.int32
        path = write_result_file(tmp_path / "results" / result_file_name(f"test/scene_1/{k:04d}"), written)
        assert path.name == f"results_test_scene_1_{k:04d}.pkl"
        loaded = load_result_file(path)[0]
        assert set(loaded) == set(RESULT_KEYS) and all(np.array_equal(loaded[key], written[key])
                                                       for key in RESULT_KEYS if key != "image_path")
        # The convention: [sR | t] with s = |size|, scales of unit diagonal.
        np.testing.assert_allclose(np.linalg.norm(loaded["pred_scales"], axis=1), 1.0, rtol=1e-6)
        RT, scales = scaled_poses(parts["pred_"]["R"], parts["pred_"]["t"], parts["pred_"]["size"])
        np.testing.assert_allclose(np.cbrt(np.linalg.det(RT[:, :3, :3])),
                                   np.linalg.norm(parts["pred_"]["size"], axis=1), rtol=1e-5)
        plain.append({**{f"{p}RTs": np.concatenate([np.concatenate([parts[p]["R"], parts[p]["t"][:, :, None]], 2),
                                                    np.tile([[[0, 0, 0, 1.0]]], (len(parts[p]["R"]), 1, 1))], 1)
                         for p in ("gt_", "pred_")},
                      **{f"{p}scales": parts[p]["size"] for p in ("gt_", "pred_")},
                      **{f"{p}class_ids": im[p + "class_ids"] for p in ("gt_", "pred_")},
                      "gt_handle_visibility": im["gt_handle_visibility"], "pred_scores": im["pred_scores"]})
    out = tmp_path / "m.json"
    assert score_main([str(tmp_path / "results"), "--out", str(out)]) == 0
    document = json.loads(out.read_text())
    reference = metrics_document(*score_images(((str(i), im) for i, im in enumerate(plain)),
                                               pred_prefix="pred_", gt_prefix="gt_"))
    for mode in ("nocs_legacy", "exact"):
        for key, row in reference["pose"][mode]["headline"].items():
            assert document["pose"][mode]["headline"][key] == pytest.approx(row, abs=1e-9, nan_ok=True), (mode, key)
    assert any(v for v in document["pose"]["exact"]["headline"]["IoU50"].values())  # not all zero
