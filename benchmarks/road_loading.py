"""How long ``tasks.load`` takes for roads of many segments (waypoint roads have thousands).

    python benchmarks/road_loading.py [--segments 100 1000 10000]

Each road is 10 m segments of random curvature within +/-0.01 1/m. Prints the load time
(model composition, MuJoCo compile, the settle to ride height) and its ratio to the
100-segment road's, measured in this one run.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import tasks


def load_time(segments: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    track = tasks.Track.from_segments([(10.0, float(k)) for k in rng.uniform(-0.01, 0.01, segments)])
    start = time.perf_counter()
    tasks.load("drive", track=track, speed=20.0).reset()
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, nargs="+", default=[100, 1000, 10000])
    args = ap.parse_args(argv)
    load_time(10)  # imports and first compile out of the figures
    times = {n: load_time(n) for n in args.segments}
    base = times[args.segments[0]]
    print(f"{'segments':>9} {'load s':>8} {'ratio':>7}")
    for n, t in times.items():
        print(f"{n:>9} {t:>8.2f} {t / base:>7.1f}")


if __name__ == "__main__":
    main(sys.argv[1:])
