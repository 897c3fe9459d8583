"""BOP results CSV: the benchmark's format read and written, bad rows named by line and field."""

from __future__ import annotations

import numpy as np
import pytest

from fsnet.formats.bop import BopEstimate, parse_results, read_results, write_results
from fsnet.geometry.rotation import random_rotation

R_TEXT = "1 0 0 0 1 0 0 0 1"


def test_the_benchmark_layout_reads_with_every_field():
    text = ("scene_id,im_id,obj_id,score,R,t,time\n"
            f"1,3,10,0.93,{R_TEXT},-12.5 45 789.25,0.051\n\n"
            "2,0,1,-1,0 -1 0 1 0 0 0 0 1,0 0 500,-1\n")
    first, second = parse_results(text)
    assert (first.scene_id, first.im_id, first.obj_id, first.score, first.time) == (1, 3, 10, 0.93, 0.051)
    assert first.R.tolist() == np.eye(3).tolist() and first.t.tolist() == [-12.5, 45.0, 789.25]
    assert second.R.tolist() == [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # row-major


def test_written_files_read_back_exactly(tmp_path):
    R = random_rotation(3, generator=__import__("torch").Generator().manual_seed(0)).double().numpy()
    estimates = [BopEstimate(1, k, 5, 0.1 * k, R[k], np.array([1 / 3, -2.0, 700.0 + k]), 0.25) for k in range(3)]
    path = write_results(tmp_path / "out.csv", estimates)
    back = read_results(path)
    assert path.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    for a, b in zip(estimates, back, strict=True):
        assert (a.scene_id, a.im_id, a.obj_id, a.score, a.time) == (b.scene_id, b.im_id, b.obj_id, b.score, b.time)
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.t, b.t)


@pytest.mark.parametrize(("row", "message"), [
    (f"1,3,10,0.9,{R_TEXT},1 2,0", "line 2: field 't': expected 3 numbers"),
    ("1,3,10,0.9,1 0 0,1 2 3,0", "line 2: field 'R': expected 9 numbers"),
    ("1,3,10,0.9,2 0 0 0 1 0 0 0 1,1 2 3,0", "line 2: field 'R': not a rotation"),
    (f"1,x,10,0.9,{R_TEXT},1 2 3,0", "line 2: field 'im_id': expected an integer"),
    (f"1,3,0,0.9,{R_TEXT},1 2 3,0", "line 2: field 'obj_id': expected >= 1"),
    (f"1,3,10,nan,{R_TEXT},1 2 3,0", "line 2: field 'score': expected a finite"),
    (f"1,3,10,0.9,{R_TEXT},1 2 3", "line 2: expected 7 comma-separated fields, got 6"),
    (f"1,3,10,0.9,{R_TEXT},1 2 inf,0", "line 2: field 't': expected finite"),
])
def test_bad_rows_name_the_line_and_field(tmp_path, row, message):
    path = tmp_path / "r.csv"
    path.write_text(f"scene_id,im_id,obj_id,score,R,t,time\n{row}\n")
    with pytest.raises(ValueError, match=message) as err:
        read_results(path)
    assert str(path) in str(err.value)


def test_the_header_is_required():
    with pytest.raises(ValueError, match="line 1: expected the header"):
        parse_results(f"1,3,10,0.9,{R_TEXT},1 2 3,0\n")
    with pytest.raises(ValueError, match="empty file"):
        parse_results("")
