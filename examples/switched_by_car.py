"""Which cars a bank switch harms and which it rescues: adapting sweeps' switched cases by CG shift and grip.

Every case the given sweeps switched to their bank, counted per bin of CG shift (the sweep draws
-0.2 to +0.2 m, + forward) and tyre grip (low: below 0.8 of the identified grip): how many pass frozen
and adapting, and how many the switch made more than 0.1 m worse (the sweep's rule,
``dhp.evaluate.sweep.made_worse``) or better. Then each case made worse, one line each. Reads the
sweep files alone (no driving): a second for eight sweeps.

    python -m examples.switched_by_car SWEEP/sweep.json [SWEEP2/sweep.json ...]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from dhp import io
from dhp.evaluate.sweep import WORSE_BY, made_worse
from examples import command_line
from examples.predict_the_switch import switched_cases

CG_BINS = ((-0.2, -0.1), (-0.1, 0.0), (0.0, 0.1), (0.1, 0.2))  # m, the sweep's draw in four
LOW_GRIP = 0.8  # below this fraction of the identified grip a car is "low grip" here


@dataclass
class Bin:
    """One CG bin and grip class: switched cases, passes each way, cases made worse and better."""

    cg: tuple[float, float]
    low_grip: bool
    switched: int = 0
    frozen_passed: int = 0
    adapting_passed: int = 0
    worse: int = 0
    better: int = 0


def cg_bin(shift: float) -> int:
    """The index in ``CG_BINS`` of a CG shift (beyond the draw, as ``--fixed`` sets it: the end bins)."""
    return next((i for i, (_, hi) in enumerate(CG_BINS) if shift < hi), len(CG_BINS) - 1)


def bins(docs: dict[str, dict]) -> tuple[list[Bin], list[tuple]]:
    """The switched cases of ``docs`` (name -> sweep.json) binned; and the cases made worse:
    ``(sweep, case, grip, CG shift, gust N, measured dead time, frozen m, adapting m)``."""
    table = [Bin(cg, low) for cg in CG_BINS for low in (True, False)]
    worse = []
    for name, doc in docs.items():
        for frozen, adapting, dead in switched_cases(doc):
            case = frozen["case"]
            row = table[2 * cg_bin(case["cg_shift"]) + (0 if case["friction"] < LOW_GRIP else 1)]
            row.switched += 1
            row.frozen_passed += bool(frozen["metrics"]["passed"])
            row.adapting_passed += bool(adapting["metrics"]["passed"])
            if made_worse(frozen, adapting):
                row.worse += 1
                worse.append((name, case["index"], case["friction"], case["cg_shift"], case["gust"], dead,
                              frozen["metrics"]["max_abs_ye"], adapting["metrics"]["max_abs_ye"]))
            elif made_worse(adapting, frozen):
                row.better += 1
    return table, worse


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", type=Path, nargs="+", help="sweep.json files of dhpcar sweep --adapt runs")
    args = ap.parse_args(argv)
    docs = {str(p): io.read_json(p) for p in args.sweeps}
    table, worse = bins(docs)
    print(f"switched cases of {len(docs)} sweeps by CG shift and grip (low: below {LOW_GRIP}); worse / better "
          f"by more than {WORSE_BY} m")
    print(f"{'CG shift m':>14} {'grip':>5} {'switched':>8} {'pass frozen':>11} {'adapting':>8} {'worse':>5} "
          f"{'better':>6}")
    for b in table:
        print(f"{b.cg[0]:+6.1f}..{b.cg[1]:+.1f} {'low' if b.low_grip else 'high':>5} {b.switched:8d} "
              f"{b.frozen_passed:11d} {b.adapting_passed:8d} {b.worse:5d} {b.better:6d}")
    for name, index, grip, cg, gust, dead, fr, ad in worse:
        print(f"made worse: {name} case {index}: grip {grip:.2f}, CG {cg:+.2f} m, gust {gust / 1000:.2f} kN, "
              f"{dead} periods measured; {fr:.2f} -> {ad:.2f} m")


if __name__ == "__main__":
    command_line(main)
