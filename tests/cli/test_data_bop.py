"""``fsnet-data check`` recognises a BOP root: the clean tiny folder passes with a per-split summary, a broken
copy fails with the problem's line, and --split takes BOP split names."""

from __future__ import annotations

from fsnet.cli.data import main


def test_a_bop_root_is_checked_as_bop(tiny_bop, capsys):
    assert main(["check", str(tiny_bop[0]), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "BOP layout; test, train" in out and "no problems" in out
    assert "  test: 2 scenes, 3 images, 4 instances: obj_000001 2, obj_000010 2" in out
    assert main(["check", str(tiny_bop[0]), "--split", "train", "--no-progress"]) == 0
    assert "  train: 3 scenes" in capsys.readouterr().out


def test_problems_are_reported_and_fail(tiny_bop_copy, capsys):
    (tiny_bop_copy / "test" / "000002" / "depth" / "000005.png").unlink()
    assert main(["check", str(tiny_bop_copy), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert f"{tiny_bop_copy}/test/000002/depth/000005.png: file missing" in out and "1 problem" in out
    assert main(["check", str(tiny_bop_copy), "--split", "train_pbr", "--no-progress"]) == 1
    assert "split folder missing" in capsys.readouterr().out


def test_nocs_roots_still_take_only_their_splits(tiny_nocs, capsys):
    assert main(["check", str(tiny_nocs[0]), "--split", "train_pbr"]) == 2
    assert "--split: expected one of" in capsys.readouterr().err
