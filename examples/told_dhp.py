"""DHP told the steering delay: the robustness sweep's cases, each driven by a controller tuned
(on the run's surrogate, from the LQR pre-structuring) through its own case's dead time.

    python -m examples.told_dhp --run logs/<run-id> [--cases 200] [--out DIR]

Tunes one U2 controller per dead time of 0-5 control periods (``dhpcar bank --run RUN --out
DIR``: the run's settings with ``prestructure=lqr`` and ``design_dead_time=D``, about 30 s each on
two cores; skipped when ``--out`` already holds a bank), then drives each case with the one of
its delay rounded to whole periods (the case's FIFO), and prints the pass rate per steering-delay
bin beside the run's own controller. A reference, like ``dhpcar sweep --references``: the delay is
told, not measured.
"""

from __future__ import annotations

import argparse
import functools
import subprocess
import sys
from pathlib import Path

from dhp.evaluate import sweep
from dhp.evaluate.adapt import bank_file, load_bank
from dhp.learn.fuzzy import TSKController
from dhp.surrogate.servo import MAX_DEAD_TIME
from tasks.interface import CONTROL_TIMESTEP


def by_dead_time(ctrl, cases, folder: str):
    """A driver factory for ``sweep.run_cases``: each case's controller tuned through its dead time."""
    bank = load_bank(folder)
    return [bank[min(MAX_DEAD_TIME, int(round(c.steer_delay / CONTROL_TIMESTEP)))] for c in cases]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory (controller.json, surrogate.json)")
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--out", type=Path, default=Path("logs/told_dhp"), help="where the tuned controllers go")
    args = ap.parse_args(argv)
    if not all(bank_file(str(args.out), d).is_file() for d in range(MAX_DEAD_TIME + 1)):
        print(f"tuning through 0-{MAX_DEAD_TIME} periods of dead time -> {args.out}", flush=True)
        subprocess.run([sys.executable, "-m", "dhp", "bank", "--run", str(args.run), "--out", str(args.out)],
                       check=True, stdin=subprocess.DEVNULL)
    ctrl = TSKController.load(args.run / "controller.json")
    cases = sweep.make_cases(args.cases)
    told = functools.partial(by_dead_time, folder=str(args.out))
    for name, driver in (("the run's controller", "dhp"), ("tuned through each case's dead time", told)):
        s = sweep.summarise(sweep.run_cases(cases, ctrl, driver=driver))
        bins = " / ".join(str(b["passed"]) for b in s["by_steering_delay"])
        print(f"{name}: {s['passed']} of {s['cases']} pass, {s['crashes']} crash; by steering delay 0-25 / 25-50 / "
              f"50-75 / 75-100 ms: {bins}", flush=True)


if __name__ == "__main__":
    main()
