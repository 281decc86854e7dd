"""The ``"u2"`` speed law's reference for one element (a MuJoCo drive's step) on Python floats against
the same Newton iteration on one-element numpy arrays (the path before), and the controller's whole
``policy`` for one step with each.

Measured side by side in this one run: the two timings of a row take turns, ``--repeats`` rounds,
and each figure is its fastest round (a neighbour's load only ever slows a round).

    python benchmarks/speed_law.py [--calls 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from task_loop import fastest_in_turns  # noqa: E402

import tasks.cost as cost  # noqa: E402
from dhp.learn.fuzzy import TSKController  # noqa: E402
from dhp.learn.tune import with_speed_law  # noqa: E402
from dhp.surrogate.bicycle import BicycleParams  # noqa: E402
from tasks.guidance import RHO_AHEAD, RHO_HAT, ROAD_NAMES, V_HAT  # noqa: E402


def _arrays(curvature, v_hat):
    """The one-element call as it went before: broadcast, then the array iteration."""
    k, v = np.broadcast_arrays(np.abs(np.asarray(curvature, dtype=float)), np.asarray(v_hat, dtype=float))
    return cost._u2_steady_speeds_newton(k, v)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    k, v_hat = np.array([0.008]), np.array([35.0])  # a turn that slows the car: the iteration runs
    assert cost.u2_steady_speeds(k, v_hat)[0] == _arrays(k, v_hat)[0]
    ctrl = with_speed_law(TSKController(), BicycleParams(), "u2")
    R = np.array([[0.0, 34.0, 0.05, 0.1, 0.01, -1.0, 0.0]])
    road = np.zeros((1, len(ROAD_NAMES)))
    road[0, [RHO_HAT, V_HAT, RHO_AHEAD]] = 0.3, 35.0, 0.3  # rad/s: a turn ahead that the law slows for
    n = args.calls

    def calls(fn):
        return lambda: [fn(k, v_hat) for _ in range(n)]

    def policies(fn):
        def run():
            with mock.patch("dhp.learn.fuzzy.u2_steady_speeds", fn):
                for _ in range(n // 10):
                    ctrl.policy(R, road)
        return run

    best = fastest_in_turns({"floats": calls(cost.u2_steady_speeds), "arrays": calls(_arrays),
                             "policy floats": policies(cost.u2_steady_speeds), "policy arrays": policies(_arrays)},
                            args.repeats)
    print(f"u2_steady_speeds, one element, {n} calls, the fastest of {args.repeats} rounds in turns")
    print(f"{'':>22} {'floats us':>10} {'arrays us':>10} {'arrays/floats':>14}")
    for label, a, b, m in (("the call", "floats", "arrays", n), ("policy (one step)", "policy floats",
                                                                  "policy arrays", n // 10)):
        print(f"{label:>22} {1e6 * best[a] / m:10.1f} {1e6 * best[b] / m:10.1f} {best[b] / best[a]:14.2f}")


if __name__ == "__main__":
    main()
