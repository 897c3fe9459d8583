"""SIGTERM / Ctrl-C during generation (fsnet.synth.stop): the pool is terminated and joined, nothing is left
half-written or running, the card stays incomplete, the process exits with 128 + the signal number, and
``resume=true`` completes the dataset."""

from __future__ import annotations

import dataclasses
import io
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from synth_tiny import tiny

from fsnet.cli.data import run_check
from fsnet.formats.nocs import NocsLayout
from fsnet.synth.generate import generate_dataset
from fsnet.synth.stop import GenerationStopped
from fsnet.utils.atomic import TEMP_GLOB


def _proc_stat(pid: int) -> tuple[int, str, int] | None:
    """``(parent pid, state, start time)`` of a live process, None if there is none (zombies count as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
    state, ppid, start = fields[0], int(fields[1]), int(fields[19])
    return None if state in ("Z", "X") else (ppid, state, start)


def _descendants(pid: int) -> dict[tuple[int, int], int]:
    """Every live descendant of ``pid`` as ``(pid, start time) -> parent pid``."""
    children: dict[int, list[tuple[int, int]]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := _proc_stat(int(entry))) is not None:
            children.setdefault(stat[0], []).append((int(entry), stat[2]))
    found, todo = {}, [pid]
    while todo:
        parent = todo.pop()
        for child in children.get(parent, []):
            if child not in found:
                found[child] = parent
                todo.append(child[0])
    return found


def _alive(processes: set[tuple[int, int]]) -> set[tuple[int, int]]:
    return {(pid, start) for pid, start in processes if (stat := _proc_stat(pid)) is not None and stat[2] == start}


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_sigterm_to_fsnet_synth_with_workers_stops_the_pool_and_the_run_resumes(tmp_path):
    exe = str(Path(sys.executable).with_name("fsnet-synth"))
    root = tmp_path / "data"
    args = [f"root={root}", "train_frames=40", "test_frames=4", "frames_per_scene=4", "camera.width=320",
            "camera.height=240", "models.train_per_category=1", "models.test_per_category=1", "min_visible_px=20",
            "workers=2", "progress=false"]
    proc = subprocess.Popen([exe, *args], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: dict[tuple[int, int], int] = {}
    deadline = time.monotonic() + 120
    while len(list(root.rglob("*_label.pkl"))) < 3 and proc.poll() is None and time.monotonic() < deadline:
        seen |= _descendants(proc.pid)
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()[1][-3000:]
    seen |= _descendants(proc.pid)
    # The pool's workers are the forkserver's children; the forkserver and the resource tracker, fsnet-synth's
    # own children, leave once it has exited (they watch a pipe from it).
    workers = {p for p, parent in seen.items() if parent != proc.pid}
    assert len(workers) >= 2, seen  # found (else the checks below prove nothing)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    at_exit = _snapshot(root)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert not _alive(workers), "pool workers outlived fsnet-synth"
    deadline = time.monotonic() + 10
    while _alive(set(seen)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(set(seen)), "processes of fsnet-synth outlived it"
    time.sleep(2.0)
    assert _snapshot(root) == at_exit, "files changed after fsnet-synth exited"
    assert not list(root.rglob(TEMP_GLOB))  # no half-written file
    lines = [line for line in err.splitlines() if line.startswith("fsnet-synth:")]
    assert len(lines) == 1 and re.fullmatch(
        rf"fsnet-synth: stopped on SIGTERM after \d+ of 44 frames; {re.escape(str(root))} is incomplete: complete "
        rf"it with `fsnet-synth root={re.escape(str(root))} resume=true` and the settings it was started with",
        lines[0]), err[-3000:]
    assert NocsLayout(root, allow_incomplete=True).dataset_card()["complete"] is False
    assert not (root / "Real" / "train_list.txt").exists()

    done = subprocess.run([exe, *args, "resume=true"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert NocsLayout(root).dataset_card()["complete"] is True
    report = io.StringIO()
    assert run_check(root, progress=False, out=report) == 0, report.getvalue()


class PreviousHandlerReached(Exception):
    pass


def _previous_handler(signum, frame):
    raise PreviousHandlerReached(signal.Signals(signum).name)


@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGINT"])
def test_a_signal_in_process_raises_generation_stopped_and_restores_the_handlers(tmp_path, monkeypatch,
                                                                                signal_name):
    from fsnet.synth import frame

    signum = signal.Signals[signal_name]
    cfg = tiny(tmp_path / "run")
    calls = []
    real_call = frame.FrameWorker.__call__

    def call(self, task):
        calls.append(task)
        if len(calls) == 3:
            signal.raise_signal(signum)  # arrives while the third frame is being rendered
        return real_call(self, task)

    monkeypatch.setattr(frame.FrameWorker, "__call__", call)
    old_term = signal.signal(signal.SIGTERM, _previous_handler)  # without the fix SIGTERM lands here
    try:
        with pytest.raises(GenerationStopped) as stopped:
            generate_dataset(cfg)
        assert signal.getsignal(signal.SIGTERM) is _previous_handler  # restored
    finally:
        signal.signal(signal.SIGTERM, old_term)
    stop = stopped.value
    assert isinstance(stop, KeyboardInterrupt)  # callers that handle Ctrl-C handle it
    assert (stop.signal_name, stop.exit_status, stop.done, stop.total) == (signal_name, 128 + signum, 2, 8)
    assert f"`fsnet-synth root={cfg.root} resume=true`" in str(stop)
    assert NocsLayout(cfg.root, allow_incomplete=True).dataset_card()["complete"] is False
    monkeypatch.setattr(frame.FrameWorker, "__call__", real_call)
    generate_dataset(dataclasses.replace(cfg, resume=True))
    assert NocsLayout(cfg.root).dataset_card()["complete"] is True
