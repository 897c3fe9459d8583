"""experiments/bench_matmul_dtypes.py measures each type against float32 and prints the ratio last."""

from __future__ import annotations

import pytest

from experiment_scripts import load_experiment


def test_the_dtype_benchmark_prints_every_type_and_the_ratio_last(capsys):
    load_experiment("bench_matmul_dtypes").main(["--size", "64", "--rounds", "2", "--threads", "1",
                                                 "--dtypes", "float32", "bfloat16", "float64"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split(":")[0].strip() for line in lines[1:4]] == ["float32", "bfloat16", "float64"]
    assert all(len(line.split("(")[1].split()) == 2 for line in lines[1:4])  # one rate per round
    assert lines[-1].startswith("bfloat16 / float32 ") and "; float64 / float32 " in lines[-1]
    assert lines[-1].endswith("x")


def test_the_dtype_benchmark_needs_float32_as_its_baseline():
    with pytest.raises(SystemExit):
        load_experiment("bench_matmul_dtypes").main(["--dtypes", "bfloat16"])
