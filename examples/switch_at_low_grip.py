"""Why a bank switch can harm a low-grip car: the cases an adapting sweep made worse, taken apart.

The cases an adapting sweep made worse than frozen, driven frozen in MuJoCo by the run's controller
and by every controller of its bank (as tuned, and with the run's steering biases, ``b0+``-``b5+``),
each as drawn and again with one perturbation taken away (by default the low grip: friction 1.0,
every other perturbation as drawn; ``--without gust,cg_shift`` takes each of those away in turn
instead).

    python -m examples.switch_at_low_grip --run RUN --bank RUN/bank --sweep SWEEP/sweep.json [--cases 42,59]
        [--without friction,gust,cg_shift,sensor_noise]

Without ``--cases``: the sweep's cases more than 0.1 m worse adapting than frozen. Prints max |y_e|
in m ("x": crashed), one row per case and variant; about 20 s for six cases and one variant on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from dhp import io
from dhp.evaluate import sweep
from dhp.evaluate.adapt import load_bank
from dhp.evaluate.sweep import FIXED_RANGES, nominal_case
from dhp.learn.fuzzy import TSKController, grafted
from examples import command_line


def bank_name(tuned_through: int, run_biases: bool) -> str:
    """A bank controller's name in these examples: ``b3`` as tuned through 3 periods, ``b3+`` with the
    run's steering biases."""
    return f"b{tuned_through}" + ("+" if run_biases else "")


def drivers(run: Path, bank: str) -> dict[str, TSKController]:
    """The run's controller, then each bank controller as tuned (``b0``-``b5``) and with the run's
    steering biases (``b0+``-``b5+``)."""
    offline = TSKController.load(run / "controller.json")
    tuned = load_bank(bank)
    return {"frozen": offline, **{bank_name(d, False): c for d, c in tuned.items()},
            **{bank_name(d, True): grafted(c, offline, ("K0",)) for d, c in tuned.items()}}


def worse_cases(doc: dict) -> list[int]:
    """The cases a sweep.json records as more than 0.1 m worse adapting than frozen (its adapting
    summary's ``cases_worse``, as ``dhpcar sweep --adapt`` writes it); none for a frozen sweep."""
    return list(doc.get("adapting", {}).get("summary", {}).get("cases_worse", []))


def without(case: sweep.Case, field: str) -> sweep.Case:
    """``case`` with the perturbation ``field`` (one of ``FIXED_RANGES``) at the nominal car's value."""
    if field not in FIXED_RANGES:
        raise SystemExit(f"--without: unknown perturbation {field!r}; known: {', '.join(FIXED_RANGES)}")
    return dataclasses.replace(case, **{field: getattr(nominal_case(), field)})


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory (controller.json)")
    ap.add_argument("--bank", required=True, help="its bank (dhpcar bank --run RUN)")
    ap.add_argument("--sweep", type=Path, required=True, help="a sweep.json of dhpcar sweep --adapt on that bank")
    ap.add_argument("--cases", help="case indices, comma-separated [default: the sweep's worse cases]")
    ap.add_argument("--without", default="friction",
                    help=f"perturbations taken away in turn, comma-separated, of {', '.join(FIXED_RANGES)} "
                         f"[default: friction]")
    args = ap.parse_args(argv)
    doc = io.read_json(args.sweep)
    by_index = {c["case"]["index"]: sweep.case_of(c) for c in doc["cases"]}
    picked = [int(i) for i in args.cases.split(",")] if args.cases else worse_cases(doc)
    unknown = [i for i in picked if i not in by_index]
    if unknown:
        raise SystemExit(f"cases {unknown} are not in {args.sweep} (0-{len(by_index) - 1})")
    if not picked:
        raise SystemExit(f"no case of {args.sweep} is more than 0.1 m worse adapting than frozen")
    fields = args.without.split(",")
    drawn = [by_index[i] for i in picked]
    cases = drawn + [without(c, f) for f in fields for c in drawn]
    labels = ["drawn"] * len(drawn) + [f"no {f}" for f in fields for _ in drawn]
    ctrls = drivers(args.run, args.bank)
    results = {name: sweep.run_frozen(cases, c.to_dict(), observer=doc.get("observer")) for name, c in ctrls.items()}
    print("case  grip  delay  variant          " + " ".join(f"{name:>6}" for name in ctrls))
    for j, case in enumerate(cases):
        cells = []
        for name in ctrls:
            m = results[name][j]["metrics"]
            cells.append(f"{m['max_abs_ye']:5.2f}" + ("x" if m["crashed"] else " "))
        print(f"{case.index:4d}  {case.friction:4.2f}  {case.steer_delay * 1e3:3.0f} ms {labels[j]:<16} "
              + " ".join(cells))


if __name__ == "__main__":
    command_line(main)
