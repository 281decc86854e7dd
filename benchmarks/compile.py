"""The numba kernels' first compile: ``dhpcar warm`` from an empty cache, on one process and on
two, side by side, then from the full cache it leaves.

    python benchmarks/compile.py [--repeats 1]

Each timing is a new ``python -m dhp warm``-like process (``dhp.app.warm.warm(workers)``) with
``NUMBA_CACHE_DIR`` pointing at a new empty folder, so nothing is shared between timings; the
last row reuses the cache the two-process timing wrote (what every later process finds). A fresh
clone or install pays the empty-cache figure once, wherever the kernels are first called.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

CODE = "from dhp.app.warm import warm; warm(workers={workers})"


def timed(workers: int, cache: str) -> float:
    """Wall seconds of one warm-up on ``workers`` processes with numba's cache in ``cache``."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", CODE.format(workers=workers)], check=True,
                   env={**os.environ, "NUMBA_CACHE_DIR": cache}, stdin=subprocess.DEVNULL)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1, help="timings per row (the median is printed)")
    args = ap.parse_args(argv)
    rows = {"empty cache, one process": [], "empty cache, two processes": [], "full cache, two processes": []}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as one, tempfile.TemporaryDirectory() as two:
            rows["empty cache, one process"].append(timed(1, one))
            rows["empty cache, two processes"].append(timed(2, two))
            rows["full cache, two processes"].append(timed(2, two))
    print(f"machine: {os.cpu_count()} cpus; dhpcar warm (every kernel), median of {args.repeats}:")
    base = statistics.median(rows["empty cache, one process"])
    for name, times in rows.items():
        t = statistics.median(times)
        print(f"  {name:<28} {t:6.1f} s  {t / base:5.2f}x")


if __name__ == "__main__":
    main()
