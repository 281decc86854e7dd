"""Surrogate throughput: car-steps per second with and without Jacobians, by batch size, beside
CommonRoad's single-track model.

    python benchmarks/surrogate.py [--seconds 1.0]

Each figure is the median of five timings of repeated steps along an s-curve,
all in this one run: the compiled surrogate (``dhp.surrogate.kernels``) with and without
Jacobians, the numpy dual-number reference (``backend="numpy"``) beside it, and the plant
alone (``step_world``, no road), which is what the reference row's model is. The
reference row is CommonRoad's single-track model (``vehicle_dynamics_st`` of
``commonroad-vehicle-models``, its Python function, one car, with an RK4 step around it at
the same 20 ms): installed for the benchmark only (``pip install
commonroad-vehicle-models==3.0.2``), never a dependency; the row is skipped without it.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate, step_world
from dhp.surrogate.servo import Servo, identified_example
from tasks.track import s_curve


def rate(step, X, u, jac, seconds):
    """Car-steps per second of ``step(X, u, jac=jac)``: the median of five timings."""
    n = X.shape[0]
    step(X, u, jac=jac)  # compiled on first use: not timed
    reps = max(2, int(seconds * 2e5 / n / (8 if jac else 1)))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            step(X, u, jac=jac)
        times.append((time.perf_counter() - t) / reps)
    return n / statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.3, help="rough time per timing")
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, numpy {np.__version__}, "
          f"OMP/BLAS threads {os.environ.get('OMP_NUM_THREADS', 'default')}\n")
    p = BicycleParams()
    print("Along roads, DHP's view (Surrogate.step: road lookups, R and dR'/dR, dR'/du):")
    print(f"{'batch':>7} {'steps/s':>14} {'steps+jac/s':>14} {'jac cost':>9} {'numpy ref +jac/s':>17} {'speed-up':>9}")
    for n in (1, 10, 1000, 10000):
        sur, ref = (Surrogate(p, Roads([s_curve(150.0)], np.zeros(n, dtype=int)), v_hat=30.0, backend=backend)
                    for backend in ("compiled", "numpy"))
        X = sur.start(s=np.linspace(0.0, 300.0, n))
        u = np.column_stack([np.full(n, 0.01), np.full(n, 0.02)])
        plain, with_jac = rate(sur.step, X, u, False, args.seconds), rate(sur.step, X, u, True, args.seconds)
        reference = rate(ref.step, X, u, True, args.seconds / 3)
        print(f"{n:>7} {plain:>14,.0f} {with_jac:>14,.0f} {plain / with_jac:>8.1f}x {reference:>17,.0f} "
              f"{with_jac / reference:>8.1f}x")
    print("\nAlong roads with the steering path (the servo's period, then the body's, Jacobians by the chain"
          "\nrule): the default's (a second-order servo and the compliance, 6 more states), the same with the"
          "\ndrive's delay (--drive lagged: 1 more), a first-order servo (2 more), beside the same batch without"
          "\nany, this run:")
    columns = ("default path", "drive delay", "first order", "without")
    print(f"{'batch':>7} " + " ".join(f"{c:>14}" for c in columns) + f" {'path cost':>10}")
    default = replace(p, servo=identified_example())
    paths = (default, replace(default, drive_delay=0.0022), replace(p, servo=Servo(0.0243)))
    for n in (1, 10, 1000, 10000):
        roads = Roads([s_curve(150.0)], np.zeros(n, dtype=int))
        rates = []
        for params in paths:
            sur = Surrogate(params, roads, v_hat=30.0)
            X = sur.start(s=np.linspace(0.0, 300.0, n))
            u = np.column_stack([np.full(n, 0.01), np.full(n, 0.02)])
            rates.append(rate(sur.step, X, u, True, args.seconds))
        body_rate = rate(Surrogate(p, roads, v_hat=30.0).step, np.ascontiguousarray(X[:, :6]), u, True, args.seconds)
        print(f"{n:>7} {rates[0]:>14,.0f} {rates[1]:>14,.0f} {rates[2]:>14,.0f} {body_rate:>14,.0f} "
              f"{body_rate / rates[0]:>9.2f}x")
    print("\nThe plant alone (step_world: what CommonRoad's model is):")
    print(f"{'batch':>7} {'steps/s':>14} {'steps+jac/s':>14}")
    for n in (1, 10000):
        X = np.zeros((n, 6))
        X[:, 1] = 30.0
        u = np.column_stack([np.full(n, 0.01), np.full(n, 0.02)])
        step = lambda X, u, jac: step_world(p, X, u, jac=jac)  # noqa: E731
        plain, with_jac = rate(step, X, u, False, args.seconds), rate(step, X, u, True, args.seconds)
        print(f"{n:>7} {plain:>14,.0f} {with_jac:>14,.0f}")
        if n == 1:
            batch_one = plain
    reference = commonroad_rate(args.seconds)
    if reference is None:
        print("\nCommonRoad's single-track model: not installed (pip install commonroad-vehicle-models==3.0.2)")
    else:
        print(f"\nCommonRoad single-track (Python, RK4, 1 car): {reference:,.0f} steps/s; "
              f"the surrogate's plant at batch 1 runs {batch_one / reference:.2f}x its rate")


def commonroad_rate(seconds: float) -> float | None:
    """Steps per second of CommonRoad's single-track model with an RK4 step (or None if absent)."""
    try:
        from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
        from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st
    except ImportError:
        return None
    p = parameters_vehicle2()
    dt = 0.02
    u = [0.0, 0.5]  # steering rate rad/s, longitudinal acceleration m/s^2

    def f(x):
        return np.asarray(vehicle_dynamics_st(list(x), u, p))

    x = np.array([0.0, 0.0, 0.02, 25.0, 0.0, 0.0, 0.0])
    reps = max(50, int(seconds * 2e4))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            k1 = f(x)
            k2 = f(x + 0.5 * dt * k1)
            k3 = f(x + 0.5 * dt * k2)
            k4 = f(x + dt * k3)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        times.append((time.perf_counter() - t) / reps)
    return 1.0 / statistics.median(times)


if __name__ == "__main__":
    main(sys.argv[1:])
