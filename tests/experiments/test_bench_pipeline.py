"""experiments/bench_pipeline.py runs end to end and prints its figures, the ratio last."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


@pytest.mark.slow
def test_the_pipeline_benchmark_prints_frames_per_second_and_the_overhead_ratio(capsys):
    path = Path(__file__).resolve().parents[2] / "experiments" / "bench_pipeline.py"
    spec = importlib.util.spec_from_file_location("bench_pipeline", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--frames", "2", "--widths", "fsnet_small"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("fsnet_small: ") and "frames/s end to end" in lines[-1]
    assert lines[-1].rstrip().endswith("x") and any(line.strip().startswith("points") for line in lines)
