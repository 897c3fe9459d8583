"""How fast this CPU multiplies matrices in each floating-point type, against float32 in the same run.

The shape network's time on the CPU is mostly matrix products (``experiments/bench_shape_net.py``), all in
float32 today. CPUs with AVX512-BF16 or AMX multiply bfloat16 matrices several times faster, which is what a
reduced-precision inference path would gain at most. The rates drift on a shared machine, so the types take
turns (``--rounds`` of each) and the ratio uses the medians over the rounds.

Usage::

    python experiments/bench_matmul_dtypes.py                 # float32 and bfloat16, 2 threads, 2048^3
    python experiments/bench_matmul_dtypes.py --dtypes float32 bfloat16 float16 --size 1024
"""

from __future__ import annotations

import argparse
import statistics

import torch

from fsnet.utils.timing import matmul_rate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    if "float32" not in args.dtypes:
        parser.error("--dtypes: float32 is the baseline and must be among them")
    torch.set_num_threads(args.threads)
    dtypes = {name: getattr(torch, name) for name in args.dtypes}
    rates: dict[str, list[float]] = {name: [] for name in dtypes}
    for _ in range(args.rounds):
        for name, dtype in dtypes.items():
            rates[name].append(matmul_rate(args.size, repeats=3, dtype=dtype))
    print(f"{args.size}^3 GEMM, {args.threads} threads, {args.rounds} rounds taking turns; GFLOP/s per round")
    for name, values in rates.items():
        print(f"{name:>9}: median {statistics.median(values):6.0f}  ({' '.join(f'{v:.0f}' for v in values)})")
    base = statistics.median(rates["float32"])
    print("; ".join(f"{name} / float32 {statistics.median(v) / base:.2f}x" for name, v in rates.items()
                    if name != "float32"))


if __name__ == "__main__":
    main()
