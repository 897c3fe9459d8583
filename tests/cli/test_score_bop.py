"""``fsnet-score --bop`` on the tiny BOP folder: the highest score per target counts, ADD-S forgives the marked
symmetry, a missing estimate fails, and a bad row stops everything with its line and field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bop_tiny import HALF_TURN_Z, SCENES
from fsnet.cli.score import main


def line(scene, im, obj, score, R, t):
    return (f"{scene},{im},{obj},{score},{' '.join(map(str, np.asarray(R, float).reshape(-1)))},"
            f"{' '.join(map(str, t))},0.1")


def truth(scene, im, obj):
    for o, R, t in SCENES["test"][scene][im]:
        if o == obj:
            return np.asarray(R, float), np.asarray(t, float)
    raise KeyError((scene, im, obj))


@pytest.fixture
def results(tmp_path):
    R1, t1 = truth(1, 0, 1)
    R5, t5 = truth(2, 5, 1)
    R10, t10 = truth(1, 0, 10)
    rows = [
        line(1, 0, 1, 0.9, R1, t1),                                # correct, highest score
        line(1, 0, 1, 0.5, R1, t1 + [100.0, 0, 0]),                # wrong, lower score: ignored
        line(2, 5, 1, 0.9, R5, t5 + [0, 50.0, 0]),                 # wrong, highest score: counts
        line(2, 5, 1, 0.1, R5, t5),                                # correct, lower score: ignored
        line(1, 0, 10, 1.0, HALF_TURN_Z @ R10, t10),               # the symmetric twin of the truth: correct
        line(1, 5, 1, 1.0, R1, t1),                                # an image without targets: ignored
    ]                                                              # (1, 3, 10) has no estimate: fails
    path = tmp_path / "results.csv"
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n" + "\n".join(rows) + "\n")
    return path


def test_accuracy_per_object_and_mean(tiny_bop, results, tmp_path, capsys):
    out = tmp_path / "metrics.json"
    assert main(["--bop", str(tiny_bop[0]), str(results), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["add_s"] == {"obj_000001": 0.5, "obj_000010": 0.5, "mean": 0.5}
    assert doc["num_targets"] == {"obj_000001": 2, "obj_000010": 2} and doc["threshold"] == 0.1
    # AUC (VOCap): obj 1 errors {0, 50 mm} -> (0.1 + 0.05 + 0.05) / 0.2; obj 10 {0, missing} -> 0.1 / 0.2
    assert doc["add_s_auc"]["obj_000001"] == pytest.approx(1.0)
    assert doc["add_s_auc"]["obj_000010"] == pytest.approx(0.5)
    printed = capsys.readouterr().out
    assert "obj_000010" in printed and "4 targets, 6 estimates" in printed


def test_targets_file_can_be_chosen(tiny_bop, results, tmp_path):
    (tmp_path / "few.json").write_text(json.dumps([{"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 1}]))
    out = tmp_path / "m.json"
    assert main(["--bop", str(tiny_bop[0]), str(results), "--targets", str(tmp_path / "few.json"),
                 "--out", str(out)]) == 0
    assert json.loads(out.read_text())["add_s"] == {"obj_000001": 1.0, "mean": 1.0}


def test_objects_restrict_the_targets_to_a_models_objects(tiny_bop, results, tmp_path):
    out = tmp_path / "m.json"
    assert main(["--bop", str(tiny_bop[0]), str(results), "--objects", "10", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["add_s"] == {"obj_000010": 0.5, "mean": 0.5} and doc["num_targets"] == {"obj_000010": 2}


def test_a_bad_row_names_line_and_field_and_nothing_is_written(tiny_bop, results, tmp_path, capsys):
    text = results.read_text().splitlines()
    text[3] = text[3].rsplit(",", 2)[0] + ",1 2,0.1"  # line 4: a t of two numbers
    results.write_text("\n".join(text) + "\n")
    out = tmp_path / "metrics.json"
    assert main(["--bop", str(tiny_bop[0]), str(results), "--out", str(out)]) == 2
    assert "line 4: field 't': expected 3 numbers" in capsys.readouterr().err
    assert not out.exists()


def test_a_target_without_its_instance_is_an_error(tiny_bop, results, tmp_path, capsys):
    (tmp_path / "bad.json").write_text(json.dumps([{"scene_id": 1, "im_id": 3, "obj_id": 1, "inst_count": 1}]))
    assert main(["--bop", str(tiny_bop[0]), str(results), "--targets", str(tmp_path / "bad.json"),
                 "--out", str(tmp_path / "m.json")]) == 2
    assert "target 0 (scene 1, image 3, obj_id 1): asks for 1 instance(s), the image annotates 0" in \
        capsys.readouterr().err
