"""The compiled extension: when it cannot be built, ``auto`` falls back to torch ops and ``native`` names why."""

from __future__ import annotations

import os

import pytest
import torch

from fsnet.ops import knn, native, nearest_index, neighbor_directions, support_max

pytestmark = pytest.mark.usefixtures("needs_native")


def test_fallback_when_the_kernel_cannot_be_built(monkeypatch):
    g = torch.Generator().manual_seed(4)
    pts = torch.randn(1, 20, 3, generator=g) * 0.05
    nbr = knn(pts, 4)
    d = neighbor_directions(pts, nbr)
    kernel = torch.randn(3, 4, generator=g)
    want = support_max(d, kernel, nbr, 2, backend="torch")
    monkeypatch.setattr(native, "_load", lambda: (None, "no C++ compiler"))
    assert native.native_kernel_error() == "no C++ compiler"
    assert torch.allclose(support_max(d, kernel, nbr, 2, backend="auto"), want)  # falls back to torch ops
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler"):
        support_max(d, kernel, nbr, 2, backend="native")
    pts = torch.randn(1, 20, 3, generator=g)
    assert torch.equal(knn(pts, 4, backend="auto"), knn(pts, 4, backend="torch"))
    assert torch.equal(nearest_index(pts, pts[:, :5], backend="auto"), nearest_index(pts, pts[:, :5], "torch"))


def test_the_lock_of_a_dead_builder_is_removed_and_a_live_ones_kept(tmp_path):
    import socket
    import subprocess
    import sys

    from fsnet.ops.native import BUILDER_FILE, clear_stale_build_lock

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / "lock").touch()
    (tmp_path / BUILDER_FILE).write_text(f"{socket.gethostname()} {os.getpid()}")
    assert not clear_stale_build_lock(tmp_path) and (tmp_path / "lock").exists()  # still building
    (tmp_path / BUILDER_FILE).write_text(f"other-host {dead.stdout.strip()}")
    assert not clear_stale_build_lock(tmp_path) and (tmp_path / "lock").exists()  # cannot know: leave it
    (tmp_path / BUILDER_FILE).write_text(f"{socket.gethostname()} {dead.stdout.strip()}")
    with pytest.warns(RuntimeWarning, match="interrupted kernel build"):
        assert clear_stale_build_lock(tmp_path)
    assert not (tmp_path / "lock").exists()
