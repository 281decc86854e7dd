"""Simulated seconds to converge and wall time of a full DHP tuning, per cost.

    python benchmarks/tuning.py [--repeats 3] [--surrogate surrogate.json] [--curriculum paper]

Runs the default tuning (``dhp.learn.tune.TuneConfig``; the paper curriculum unless asked; U2 with
each speed law)
on a surrogate (the nominal one, or a
``surrogate.json`` as ``dhpcar identify`` writes it) with seeds 0..repeats-1 and prints,
per cost, the median simulated driving time until every later episode stays within
0.5 m without a crash (all ten cars together, comparable with the paper's ~600 s of
sequential driving), the median wall time, and the training's speed: simulated car-seconds
driven (all ten cars) per wall second, i.e. how many times faster than real time DHP trains.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from pathlib import Path

from dhp.app.stages import load_surrogate
from dhp.learn.train import TrainingDiverged
from dhp.learn.tune import TuneConfig, tune


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--surrogate", type=Path, default=None, help="surrogate.json (default: nominal parameters)")
    ap.add_argument("--curriculum", default="paper", help="paper (the ten curves: comparable with the paper's "
                                                           "~600 s), mixed (the default tuning's) or envelope")
    args = ap.parse_args(argv)
    params, provenance = load_surrogate(args.surrogate)
    print(f"surrogate: {provenance['source']}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}\n")
    print(f"{'cost':>5} {'speed law':>10} {'converged runs':>15} {'diverged':>9} {'sim s to converge (median)':>27} "
          f"{'wall s (median)':>16} {'car-s per wall s':>17}")
    # U2 with its default speed law and with the paper's side by side (the "u2" law's reference and bounds cost
    # numpy work every step); U1 always has the paper's
    for cost, law in (("U2", "u2"), ("U2", "paper"), ("U1", "paper")):
        conv, wall, rate, diverged = [], [], [], 0
        for seed in range(args.repeats):
            try:
                res = tune(params, TuneConfig(cost=cost, seed=seed, curriculum=args.curriculum, speed_law=law))
            except TrainingDiverged:  # a seed the tuning itself would drop: counted, not timed
                diverged += 1
                continue
            wall.append(res.wall_time)
            rate.append(res.sim_seconds_per_car * res.y_e.shape[1] / res.wall_time)  # all its cars
            c = res.sim_seconds_to_converge(res.y_e.shape[1])
            if c is not None:
                conv.append(c)
        med = f"{statistics.median(conv):.0f}" if conv else "-"
        timed = (f"{statistics.median(wall):>16.1f} {statistics.median(rate):>16.0f}x" if wall else
                 f"{'-':>16} {'-':>17}")
        print(f"{cost:>5} {law:>10} {len(conv):>7}/{args.repeats:<7} {diverged:>9} {med:>27} {timed}")


if __name__ == "__main__":
    main(sys.argv[1:])
