"""``fsnet-score`` on result files the tests write, in pickle and JSON form, and its error paths."""

from __future__ import annotations

import collections
import json
import pickle
import subprocess
import sys

import numpy as np
import pytest

from fsnet.cli.score import main
from fsnet.metrics.nocs_reference import evaluate_reference
from random_results import random_nocs_results


def _write_pickles(folder, images):
    folder.mkdir(parents=True, exist_ok=True)
    for i, im in enumerate(images):
        (folder / f"results_{i:04d}.pkl").write_bytes(pickle.dumps(im, protocol=2))


def _to_json(images):
    return [{k: v.tolist() for k, v in im.items()} for im in images]


@pytest.fixture()
def images():
    return random_nocs_results(10, seed=11)


def test_pickle_folder_and_json_agree_with_reference(tmp_path, images, capsys):
    _write_pickles(tmp_path / "pkl", images)
    (tmp_path / "all.json").write_text(json.dumps(_to_json(images)))
    assert main([str(tmp_path / "pkl"), "--out", str(tmp_path / "a.json")]) == 0
    table = capsys.readouterr().out
    assert main([str(tmp_path / "all.json"), "--out", str(tmp_path / "b.json")]) == 0
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a == b and list(a) == ["num_images", "pose"] and a["num_images"] == 10
    assert list(a["pose"]) == ["nocs_legacy", "exact"]  # the default modes, in this order
    legacy = a["pose"]["nocs_legacy"]
    ref = evaluate_reference(images)
    assert legacy["headline"]["IoU50"]["mean"] == pytest.approx(ref["iou_ap"][-1, 50], abs=1e-6)
    assert legacy["headline"]["10deg5cm"]["camera"] == pytest.approx(ref["pose_ap"][2, 10, 10], abs=1e-6)
    assert len(legacy["curves"]["iou"]["ap"]["mean"]) == 101
    assert np.array(legacy["curves"]["pose"]["ap"]["mug"]).shape == (62, 22)
    for key in ("IoU25", "IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm"):
        assert key in table and set(legacy["headline"][key]) == {"bottle", "bowl", "camera", "can", "laptop",
                                                                  "mug", "mean"}
    # One table per mode, in the document's order.
    assert table.index("IoU mode nocs_legacy") < table.index("IoU mode exact")
    mean_lines = [line for line in table.splitlines() if line.startswith("mean")]
    assert len(mean_lines) == 2
    for line, mode in zip(mean_lines, ("nocs_legacy", "exact"), strict=True):
        assert f"{100 * a['pose'][mode]['headline']['IoU25']['mean']:.1f}" in line
    exact_ref = evaluate_reference(images, iou_mode="exact")
    assert a["pose"]["exact"]["headline"]["IoU75"]["mean"] == pytest.approx(exact_ref["iou_ap"][-1, 75], abs=1e-6)


def test_iou_mode_flag_and_nan_as_null(tmp_path, images):
    for im in images:  # remove every bottle: bottle AP becomes undefined (NaN) when predictions remain
        keep = im["gt_class_ids"] != 1
        for key in ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility"):
            im[key] = im[key][keep]
    images[0]["pred_class_ids"][0] = 1
    _write_pickles(tmp_path / "r", images)
    out = tmp_path / "m.json"
    assert main([str(tmp_path / "r"), "--iou", "exact", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert list(doc["pose"]) == ["exact"]
    headline = doc["pose"]["exact"]["headline"]
    assert headline["IoU25"]["bottle"] is None and headline["IoU25"]["mean"] is None
    assert "NaN" not in out.read_text()
    assert main([str(tmp_path / "r"), "--iou", "aabb", "exact", "aabb", "--out", str(out)]) == 0
    assert list(json.loads(out.read_text())["pose"]) == ["aabb", "exact"]


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda im: im.pop("gt_RTs"), r"results_0001\.pkl: image 0: missing field\(s\) \['gt_RTs'\]"),
        (lambda im: im.update(pred_scales=np.ones((len(im["pred_scores"]), 2))),
         r"results_0001\.pkl: image 0: field 'pred_scales' has shape"),
        (lambda im: im["pred_RTs"].__setitem__((0, 0, 3), np.nan),
         r"results_0001\.pkl: image 0: field 'pred_RTs' holds NaN"),
        (lambda im: im["gt_class_ids"].__setitem__(0, 9), r"field 'gt_class_ids' holds 9, outside 1..6"),
        # Values compute() used to meet unchecked (a traceback without file or image, or silent nonsense):
        (lambda im: im["pred_scales"].__setitem__((2, 1), -0.1),
         r"results_0001\.pkl: image 0: field 'pred_scales' holds extents <= 0: .* \(entry 2\)"),
        (lambda im: im["gt_scales"].__setitem__((0, 0), 0.0),
         r"results_0001\.pkl: image 0: field 'gt_scales' holds extents <= 0: .* \(entry 0\)"),
        (lambda im: im["gt_RTs"].__setitem__((1, 0, 1), im["gt_RTs"][1, 0, 1] + 0.3),
         r"results_0001\.pkl: image 0: field 'gt_RTs' has a 3x3 part that is not a scaled rotation .*\(entry 1\)"),
        (lambda im: im["pred_RTs"].__setitem__((0, slice(None, 3), 0), -im["pred_RTs"][0, :3, 0]),
         r"results_0001\.pkl: image 0: field 'pred_RTs' has a 3x3 part with non-positive determinant"),
        (lambda im: im["pred_RTs"].__setitem__((1, 3, 0), 0.5),
         r"results_0001\.pkl: image 0: field 'pred_RTs' has a last row other than \[0, 0, 0, 1\]"),
        (lambda im: im["gt_handle_visibility"].__setitem__(0, 2),
         r"results_0001\.pkl: image 0: field 'gt_handle_visibility' holds 2 \(entry 0\), expected 0 or 1"),
    ],
)
def test_bad_files_name_file_image_and_field(tmp_path, images, capsys, corrupt, message):
    corrupt(images[1])
    _write_pickles(tmp_path / "r", images)
    out = tmp_path / "m.json"
    assert main([str(tmp_path / "r"), "--out", str(out)]) == 2
    assert pytest.importorskip("re").search(message, capsys.readouterr().err)
    assert not out.exists() and not list(tmp_path.glob("*.tmp"))


def test_json_list_error_names_the_image_index(tmp_path, images, capsys):
    data = _to_json(images)
    del data[3]["pred_scores"]
    (tmp_path / "all.json").write_text(json.dumps(data))
    assert main([str(tmp_path / "all.json"), "--out", str(tmp_path / "m.json")]) == 2
    assert "all.json: image 3: missing field(s) ['pred_scores']" in capsys.readouterr().err


def test_forbidden_pickle_and_unreadable_files_are_refused(tmp_path, capsys):
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps(collections.Counter(a=1)))
    assert main([str(evil), "--out", str(tmp_path / "m.json")]) == 2
    assert "evil.pkl: refusing to load collections.Counter" in capsys.readouterr().err
    broken = tmp_path / "broken.pkl"
    broken.write_bytes(b"\x80\x02garbage")
    assert main([str(broken), "--out", str(tmp_path / "m.json")]) == 2
    assert "broken.pkl: not a readable pickle" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.json")]) == 2
    assert "missing.json: no such file or folder" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


def test_installed_command_runs_from_any_directory(tmp_path, images):
    (tmp_path / "r.json").write_text(json.dumps(_to_json(images[:3])))
    exe = [sys.executable, "-m", "fsnet.cli.score"]
    proc = subprocess.run([*exe, "r.json", "--out", "m.json"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "m.json").exists() and "mean" in proc.stdout
