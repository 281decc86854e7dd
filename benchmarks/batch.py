"""Many MuJoCo cars at once: the validation roads driven one by one, as one batch (the physics
on one or two threads) and as batches on a process pool, side by side in this one run.

Each figure is the median of ``--repeats`` timings of the MuJoCo drives alone (the roads'
tasks built inside each timing, as validation builds them); the ratios to the one-by-one
drive are what to compare across machines. Every way gives the same traces, bit for bit
(checked here, and in ``tests/test_batch.py``).

    python benchmarks/batch.py [--controller tests/data/controller.json] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from dhp.evaluate.validate import drive_many_mujoco, drive_mujoco, mujoco_traces, roads
from dhp.learn.fuzzy import TSKController


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="tests/data/controller.json")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="the three quick roads, one repeat")
    args = ap.parse_args(argv)
    ctrl = TSKController.load(args.controller)
    specs = roads(quick=args.quick)
    drive_args = ("U2", "magic_formula", ctrl.vehicle, ctrl.previews)
    ways = {
        "one by one": lambda: [drive_mujoco(ctrl, s, *drive_args) for s in specs],
        "one batch, 1 thread": lambda: drive_many_mujoco(ctrl, specs, *drive_args, threads=1),
        "one batch, 2 threads": lambda: drive_many_mujoco(ctrl, specs, *drive_args, threads=2),
        "2 processes, a batch each": lambda: mujoco_traces(ctrl, specs, *drive_args, None, 2, None),
    }
    times = {name: [] for name in ways}
    states = {}
    for _ in range(1 if args.quick else args.repeats):
        for name, way in ways.items():  # in turn, so that a drift of the machine's speed meets every way
            t = time.perf_counter()
            traces = way()
            times[name].append(time.perf_counter() - t)
            states[name] = np.concatenate([tr.state for tr in traces])
    steps = len(states["one by one"])
    base = statistics.median(times["one by one"])
    print(f"MuJoCo drives of {len(specs)} validation roads ({steps} control steps, {steps * 0.02:.0f} s driven):")
    print(f"{'way':>28} {'wall s':>8} {'x real time':>12} {'vs one by one':>14} {'same traces':>12}")
    for name in ways:
        wall = statistics.median(times[name])
        same = np.array_equal(states[name], states["one by one"])
        print(f"{name:>28} {wall:8.2f} {steps * 0.02 / wall:12.0f} {base / wall:13.2f}x {str(same):>12}")


if __name__ == "__main__":
    main(sys.argv[1:])
