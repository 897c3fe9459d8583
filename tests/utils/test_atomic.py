"""The atomic writer (fsnet.utils.atomic): files appear complete or not at all, temporaries never remain."""

from __future__ import annotations

import json
import os

import pytest

from fsnet.utils.atomic import TEMP_GLOB, atomic_write_bytes, atomic_write_files, atomic_write_json


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_writes_files_in_order_creating_folders(tmp_path):
    a, b = tmp_path / "x" / "a.bin", tmp_path / "y" / "z" / "b.txt"
    assert atomic_write_files([(a, b"first"), (str(b), b"second")]) == [a, b]
    assert a.read_bytes() == b"first" and b.read_bytes() == b"second"
    assert atomic_write_bytes(a, b"again") == a and a.read_bytes() == b"again"
    assert not list(tmp_path.rglob(TEMP_GLOB))


def test_failure_while_writing_midway_leaves_no_partial_file(tmp_path):
    old = tmp_path / "b.bin"
    old.write_bytes(b"old content")
    items = [(tmp_path / "a.bin", b"a"), (old, b"new content"), (tmp_path / "c.bin", None)]  # None: write fails
    with pytest.raises(TypeError):
        atomic_write_files(items)
    assert _listing(tmp_path) == ["b.bin"]  # no temporary file, nothing new renamed into place
    assert old.read_bytes() == b"old content"


def test_interrupt_between_renames_keeps_earlier_files_and_removes_temporaries(tmp_path, monkeypatch):
    real_replace = os.replace
    calls = []

    def failing(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C between two renames
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_files([(tmp_path / n, n.encode()) for n in ("a", "b", "c")])
    monkeypatch.setattr(os, "replace", real_replace)
    assert _listing(tmp_path) == ["a"] and (tmp_path / "a").read_bytes() == b"a"


def test_json_is_standard_newline_terminated_and_refused_before_writing(tmp_path):
    path = atomic_write_json(tmp_path / "d.json", {"b": [1, None], "a": 0.5}, indent=2, sort_keys=True)
    assert path.read_text() == '{\n  "a": 0.5,\n  "b": [\n    1,\n    null\n  ]\n}\n'
    assert json.loads(atomic_write_json(path, {"k": 1}).read_text()) == {"k": 1}
    for bad in ({"x": float("nan")}, {"x": object()}):
        with pytest.raises(ValueError, match=r"d\.json: expected plain JSON data"):
            atomic_write_json(path, bad)
    assert json.loads(path.read_text()) == {"k": 1}  # the old file is untouched
    assert _listing(tmp_path) == ["d.json"]
