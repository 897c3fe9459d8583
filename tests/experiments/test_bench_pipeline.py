"""experiments/bench_pipeline.py runs end to end and prints its figures, the ratio last."""

from __future__ import annotations

import pytest

from experiment_scripts import load_experiment


@pytest.mark.slow
def test_the_pipeline_benchmark_prints_frames_per_second_and_the_overhead_ratio(capsys):
    load_experiment("bench_pipeline").main(["--frames", "2", "--widths", "fsnet_small"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("fsnet_small: ") and "frames/s end to end" in lines[-1]
    assert lines[-1].rstrip().endswith("x") and any(line.strip().startswith("points") for line in lines)
