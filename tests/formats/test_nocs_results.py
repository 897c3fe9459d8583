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
