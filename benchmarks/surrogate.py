"""Surrogate throughput: car-steps per second with and without Jacobians, by batch size.

    python benchmarks/surrogate.py [--seconds 1.0]

Each figure is the median of five timings of repeated steps along an s-curve,
all in this one run; the last column is the price of the Jacobians as a ratio.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate
from tasks.track import s_curve


def rate(sur, X, u, jac, seconds):
    n = X.shape[0]
    reps = max(2, int(seconds * 2e5 / n / (8 if jac else 1)))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            sur.step(X, u, jac=jac)
        times.append((time.perf_counter() - t) / reps)
    return n / statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.3, help="rough time per timing")
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, numpy {np.__version__}, "
          f"OMP/BLAS threads {os.environ.get('OMP_NUM_THREADS', 'default')}\n")
    print(f"{'batch':>7} {'steps/s':>14} {'steps+jac/s':>14} {'jac cost':>9}")
    p = BicycleParams()
    for n in (1, 10, 1000, 10000):
        sur = Surrogate(p, Roads([s_curve(150.0)], np.zeros(n, dtype=int)), v_hat=30.0)
        X = sur.start(s=np.linspace(0.0, 300.0, n))
        u = np.column_stack([np.full(n, 0.01), np.full(n, 0.02)])
        plain, with_jac = rate(sur, X, u, False, args.seconds), rate(sur, X, u, True, args.seconds)
        print(f"{n:>7} {plain:>14,.0f} {with_jac:>14,.0f} {plain / with_jac:>8.1f}x")


if __name__ == "__main__":
    main(sys.argv[1:])
