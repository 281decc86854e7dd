"""Every benchmark in one command, with the machine's description first.

    python benchmarks/all.py [--quick]

1. the task loop's real-time factor and its ratio to raw ``mj_step`` (both tyre modes);
2. the surrogate's throughput by batch size, with and without Jacobians;
3. simulated seconds to converge and wall time of a DHP tuning (U2 and U1);
4. the validation wall time (the tuned controller on all 15 roads, MuJoCo + surrogate);
5. the MuJoCo drives one by one, as a batch and as batches on a process pool (``batch.py``);
6. the chase camera's CPU time per frame by the ground's rendering grid (``camera.py``);
7. the numba kernels' first compile, ``dhpcar warm`` on one process and on two (``compile.py``);
8. the ``"u2"`` speed law's reference for one MuJoCo step, floats against arrays (``speed_law.py``).

Figures that vary from run to run are medians of repeats or ratios measured side
by side in this one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import batch as batch_bench  # noqa: E402
import camera as camera_bench  # noqa: E402
import compile as compile_bench  # noqa: E402
import speed_law as speed_law_bench  # noqa: E402
import surrogate as surrogate_bench  # noqa: E402
import task_loop  # noqa: E402

from dhp.evaluate.validate import roads, validate  # noqa: E402
from dhp.learn.tune import TuneConfig, tune  # noqa: E402
from dhp.surrogate.bicycle import BicycleParams  # noqa: E402


def machine() -> str:
    cpu = "unknown cpu"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}; {os.cpu_count()} cpus; {platform.system()} {platform.machine()}; python {platform.python_version()}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, shorter timings")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}\n")
    task_loop.main(["--seconds", "5" if args.quick else "10", "--repeats", "1" if args.quick else "3"])
    print()
    surrogate_bench.main(["--seconds", "0.1" if args.quick else "0.3"])
    print()
    print(f"{'tuning':>7} {'sim s to converge':>18} {'wall s':>8}")
    results = {}
    for cost in ("U2", "U1"):
        res = tune(BicycleParams(), TuneConfig(cost=cost, passes=3.0 if args.quick else 12.0, curriculum="paper"))
        conv = res.sim_seconds_to_converge(10)
        results[cost] = res
        print(f"{cost:>7} {'-' if conv is None else f'{conv:.0f}':>18} {res.wall_time:>8.1f}")
    print()
    specs = roads(quick=args.quick)
    times = []
    for _ in range(1 if args.quick else 2):
        t = time.perf_counter()
        validate(results["U2"].controller, specs)
        times.append(time.perf_counter() - t)
    sim = sum(r.track.length / r.speed for r in specs)
    wall = statistics.median(times)
    print(f"validation: {len(specs)} roads, ~{sim:.0f} s driven per plant, {wall:.1f} s wall (median), "
          f"{sim / wall:.1f}x real time for MuJoCo + surrogate together")
    print()
    batch_bench.main(["--quick"] if args.quick else [])
    print()
    camera_bench.main(["--frames", "10", "--repeats", "1"] if args.quick else [])
    print()
    compile_bench.main([])
    print()
    speed_law_bench.main(["--calls", "2000", "--repeats", "1"] if args.quick else [])


if __name__ == "__main__":
    main(sys.argv[1:])
