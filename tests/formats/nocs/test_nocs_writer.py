"""Writing the NOCS layout (fsnet.formats.nocs.writer): deterministic, atomic, validated."""

from __future__ import annotations

import fractions
import os

import numpy as np
import pytest

from fsnet.formats.nocs import (
    SUFFIXES,
    NocsFrame,
    frame_prefix,
    write_frame,
    write_split_list,
)
from fsnet.utils import atomic
from nocs_tiny import build_tiny_nocs, make_frame


def _write(prefix, arrays, **kw):
    return write_frame(prefix, arrays["color"], arrays["depth"], arrays["mask"], arrays["coord"],
                       arrays["meta"], arrays["label"], **kw)



def test_writes_are_deterministic_byte_for_byte(tmp_path):
    arrays = make_frame("test", 0, np.random.default_rng(3))
    a, b = _write(tmp_path / "a" / "0000", arrays), _write(tmp_path / "b" / "0000", arrays)
    for kind in SUFFIXES:
        assert a.path(kind).read_bytes() == b.path(kind).read_bytes(), kind
    root_a, root_b = tmp_path / "ra", tmp_path / "rb"
    build_tiny_nocs(root_a, seed=5)
    build_tiny_nocs(root_b, seed=5)
    files_a = sorted(p.relative_to(root_a) for p in root_a.rglob("*") if p.is_file())
    assert files_a == sorted(p.relative_to(root_b) for p in root_b.rglob("*") if p.is_file())
    assert all((root_a / f).read_bytes() == (root_b / f).read_bytes() for f in files_a)



def _listing(folder):
    return sorted(p.name for p in folder.iterdir())



def test_failure_while_writing_leaves_nothing(tmp_path, monkeypatch):
    arrays = make_frame("test", 0, np.random.default_rng(0))
    real = atomic._write_temp
    calls = []

    def failing(path, data):
        calls.append(path)
        if len(calls) == 4:
            raise OSError("disk full (simulated)")
        return real(path, data)

    monkeypatch.setattr(atomic, "_write_temp", failing)
    folder = tmp_path / "scene_1"
    with pytest.raises(OSError, match="simulated"):
        _write(folder / "0000", arrays)
    assert len(calls) == 4
    assert _listing(folder) == []  # no temporary files, no half frame



def test_failure_while_renaming_leaves_an_incomplete_frame_without_temporaries(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    old, new = make_frame("test", 0, rng), make_frame("test", 0, rng)
    folder = tmp_path / "scene_1"
    frame = _write(folder / "0000", old)
    assert frame.is_complete()
    real_replace = os.replace
    calls = []

    def failing(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError("power cut (simulated)")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="simulated"):
        _write(folder / "0000", new)
    monkeypatch.setattr(os, "replace", real_replace)
    assert not any(name.endswith(".tmp") for name in _listing(folder))
    # the old label went first, so the half-rewritten frame cannot pass as complete
    assert not frame.is_complete()
    np.testing.assert_array_equal(frame.load_color(), new["color"])  # renamed before the failure
    np.testing.assert_array_equal(frame.load_mask(), old["mask"])  # not reached



def test_writer_validates_inputs(tmp_path):
    arrays = make_frame("train", 0, np.random.default_rng(0))
    prefix = tmp_path / "s" / "0000"
    bad_depth = dict(arrays, depth=arrays["depth"].astype(np.float32))
    with pytest.raises(ValueError, match=r"depth_mm: expected a \(H, W\) uint16 array, got float32"):
        _write(prefix, bad_depth)
    with pytest.raises(ValueError, match=r"mask: expected size \(H, W\) = \(48, 64\)"):
        _write(prefix, dict(arrays, mask=arrays["mask"][:-1]))
    mask = arrays["mask"].copy()
    mask[0, 0] = 9
    with pytest.raises(ValueError, match=r"mask: instance id\(s\) \[9\] not in the meta file"):
        _write(prefix, dict(arrays, mask=mask))
    label = dict(arrays["label"], class_ids=np.array([1, 7]))
    with pytest.raises(ValueError, match=r"class_ids outside 1..6: \[1\] = 7"):
        _write(prefix, dict(arrays, label=label))
    label = dict(arrays["label"], extra=fractions.Fraction(1, 2))
    with pytest.raises(ValueError, match="restricted unpickler refuses"):
        _write(prefix, dict(arrays, label=label))
    with pytest.raises(ValueError, match="listed twice"):
        _write(prefix, dict(arrays, meta=arrays["meta"] + [(1, 1, "x")]))
    assert not (tmp_path / "s").exists() or _listing(tmp_path / "s") == []



def test_coord_none_writes_no_nocs_map_and_removes_an_old_one(tmp_path):
    arrays = make_frame("train", 0, np.random.default_rng(0))
    frame = _write(tmp_path / "0000", arrays)
    assert frame.has_coord()
    _write(tmp_path / "0000", dict(arrays, coord=None))
    assert not frame.has_coord() and frame.is_complete()



def test_write_split_list_accepts_frames_and_names(tmp_path):
    prefix = frame_prefix(tmp_path, "test", 3, 7)
    assert prefix == tmp_path / "Real" / "test" / "scene_3" / "0007"
    path = write_split_list(tmp_path, "test", [NocsFrame(prefix), "test/scene_1/0000"])
    assert path.read_text() == "test/scene_3/0007\ntest/scene_1/0000\n"
    with pytest.raises(ValueError, match="must be a relative path"):
        write_split_list(tmp_path, "test", ["/abs/0000"])

