"""Real-time factor of the MuJoCo task loop and of ``Physics.step`` against raw ``mj_step``, both
tyre modes, both actuations (the compiled callback and the Python reference).

All figures are measured side by side in this one run on the same model; the
ratios are what to compare across machines. The three timings of a row take turns,
``--repeats`` rounds of them, and each figure is its fastest round: on a shared machine
a neighbour's load only ever slows a round, so the fastest is the closest to the code's
own cost, and the turns keep a slow minute from landing on one column only.

    python benchmarks/task_loop.py [--seconds 20] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import tasks  # noqa: E402
from tasks.car import ACTUATIONS, TYRE_MODES  # noqa: E402


def fastest_in_turns(fns: dict, repeats: int) -> dict:
    """Each of ``fns`` timed ``repeats`` times, taking turns; the fastest time of each."""
    best = {name: math.inf for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per timing")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    spec = tasks.TRAINING_CURVES[8]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"python {platform.python_version()}, mujoco {mujoco.__version__}")
    print(f"road {spec.name}, {args.seconds:g} s simulated per timing, the fastest of {args.repeats} rounds in turns\n")
    print("Physics.step is driven as the task drives it: step(10) per 20 ms control period.\n")
    print(f"{'tyres':>14} {'actuation':>10} {'raw mj_step RTF':>16} {'Physics.step RTF':>17} {'step/raw':>9} "
          f"{'task loop RTF':>14} {'task/raw':>9}")
    for mode in TYRE_MODES:
        for actuation in ACTUATIONS:
            rtf = measure(tasks.load(spec.name, tyres=mode, actuation=actuation), spec.speed, args.seconds,
                          args.repeats)
            print(f"{mode:>14} {actuation:>10} {rtf['raw']:16.0f} {rtf['physics']:17.1f} "
                  f"{rtf['physics'] / rtf['raw']:9.3f} {rtf['task']:14.1f} {rtf['task'] / rtf['raw']:9.3f}")


def measure(env, speed, seconds, repeats):
    """Real-time factors of raw mj_step, Physics.step (tyres and actuation) and the task loop."""
    physics = env.physics
    n_control = int(round(seconds / env.control_timestep()))
    n_physics = n_control * 10

    def raw():
        with physics.reset_context():
            physics.place(0.0, 0.0, 0.0, speed)
        mujoco.mj_step(physics.model.ptr, physics.data.ptr, n_physics)

    def stepped():
        with physics.reset_context():
            physics.place(0.0, 0.0, 0.0, speed)
        physics.set_command(0.0, 0.0)
        for _ in range(n_control):
            physics.step(10)

    def task_loop():
        env.reset()
        action = np.zeros(2)
        for _ in range(n_control):
            env.step(action)

    best = fastest_in_turns({"raw": raw, "physics": stepped, "task": task_loop}, repeats)
    return {name: seconds / t for name, t in best.items()}


if __name__ == "__main__":
    main(sys.argv[1:])
