"""What each piece of knowledge of the car is worth: the robustness sweep's cases driven by the
LQR with the TSK steering rules' structure, told nothing, the steering delay, the grip, or both.

    python -m examples.told_references --run logs/<run-id> [--cases 200]

Each variant is ``dhp.evaluate.sweep.told_lqr(..., static=True, told=...)`` on the run's
surrogate; ``dhpcar sweep --references`` drives the last one (``lqr_told_static``) beside the
tuned controller. Prints the pass rate per steering-delay bin for each (about 1 min per variant
for 200 cases on two cores).
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

from dhp.evaluate import sweep
from dhp.learn.fuzzy import TSKController

VARIANTS = {"nothing": (), "the delay": ("delay",), "the grip": ("grip",), "both": ("delay", "grip")}


def told_drivers(ctrl, cases, told):
    """A driver factory for ``sweep.run_cases``: each case's TSK-structured LQR told ``told``."""
    return [sweep.told_lqr(ctrl.surrogate_params(), case, static=True, told=told) for case in cases]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory (controller.json)")
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    ctrl = TSKController.load(args.run / "controller.json")
    cases = sweep.make_cases(args.cases)
    print(f"{'told':>10} {'passed':>7} {'crashes':>8}   by steering delay 0-25 / 25-50 / 50-75 / 75-100 ms")
    for name, told in VARIANTS.items():
        results = sweep.run_cases(cases, ctrl, workers=args.workers,
                                  driver=functools.partial(told_drivers, told=told))
        s = sweep.summarise(results)
        bins = " / ".join(str(b["passed"]) for b in s["by_steering_delay"])
        print(f"{name:>10} {s['passed']:>7} {s['crashes']:>8}   {bins}", flush=True)


if __name__ == "__main__":
    main()
