"""Every bank choice per measured dead time scored on adapting sweeps: does one leave no case worse?

Every case adapting sweeps switched to their bank, driven frozen in MuJoCo from the start by each of
the bank's controllers (1-5 periods, as tuned and with the run's steering biases); then every choice
of one of them per measured dead time of 3, 4 and 5 periods (``AdaptConfig.bank_choice``, with
``bank_biases`` per dead time) scored on the sweeps: cases passing and cases more than 0.1 m worse
than frozen (the cases a choice does not touch count as their sweep drove them).

    python -m examples.bank_choices --run RUN --bank RUN/bank --sweep S0/sweep.json [S1/sweep.json ...]
        [--save drives.json] [--drives drives.json] [--best 10] [--adapting]

The switched drive starts after a second on the road's first straight; a drive from the start is its
stand-in, and the script prints how far the sweep's own choice driven so stands from the sweep's
adapting drives. About 2 minutes per sweep on two cores (``--save`` keeps the drives, ``--drives``
scores saved ones again). With ``--adapting`` each controller's drive is the case's adapting drive
itself, its switch taking that controller (the sweep's own adapting configuration otherwise: the
grip's speed law, the first second frozen, the guards), so the scores are what a sweep with that
choice gives; about 3 minutes per sweep (the choice for a ``--drive-steer`` run's bank was made so:
docs/ROBUSTNESS.md, "The configurations that meet the identification targets").
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import re
from pathlib import Path

import numpy as np

from dhp import io
from dhp.app.config import from_dict
from dhp.evaluate import sweep
from dhp.evaluate.adapt import AdaptConfig
from dhp.evaluate.sweep import made_worse
from dhp.learn.fuzzy import TSKController
from examples import command_line
from examples.predict_the_switch import switched_cases
from examples.switch_at_low_grip import bank_name, drivers

CHOSEN = (3, 4, 5)  # the measured dead times a choice is made for (switch_from 3: below it, no switch)


def candidates(run: Path, bank: str) -> dict[str, TSKController]:
    """The bank's controllers by name: ``b1``-``b5`` as tuned, ``b1+``-``b5+`` with the run's steering
    biases (``examples.switch_at_low_grip.drivers`` without the frozen one and the 0-period ones)."""
    return {name: c for name, c in drivers(run, bank).items()
            if name not in ("frozen", bank_name(0, False), bank_name(0, True))}


def choosing(config: AdaptConfig, dead: int, name: str) -> AdaptConfig:
    """``config`` with its switch at a measured ``dead`` periods taking the bank controller ``name``
    (``b3``: tuned through 3 periods, as tuned; ``b3+``: with the run's steering biases), unblended."""
    found = re.fullmatch(r"b(\d)(\+?)", name)
    if found is None:
        raise ValueError(f"a bank controller's name is b<dead time> or b<dead time>+, got {name!r}")
    def at(values: tuple, value) -> tuple:
        return tuple(value if d == dead else v for d, v in enumerate(values))
    return dataclasses.replace(config, bank_choice=at(config.bank_choice, int(found[1])),
                               bank_biases=at(config.bank_biases, "offline" if found[2] else "bank"),
                               bank_blend=at(config.bank_blend, 1.0))


def _adapting_drives(rows: list, cases: list, config: AdaptConfig, offline: TSKController, names,
                     observer) -> dict[str, list[dict]]:
    """Each switched case's adapting drive from ``offline`` with its switch taking each of ``names``."""
    driven = {name: [None] * len(rows) for name in names}
    for dead in sorted({d for _, _, d in rows}):
        at = [k for k, (_, _, d) in enumerate(rows) if d == dead]
        for name in names:
            done = sweep.run_cases([cases[k] for k in at], offline, adapt=choosing(config, dead, name),
                                   observer=observer)
            for k, r in zip(at, done):
                driven[name][k] = r["metrics"]
    return driven


def drives(doc: dict, controllers: dict[str, TSKController], adapting_from: TSKController | None = None) -> dict:
    """One sweep's switched cases driven by every controller: ``{"own", "rows", "others"}``: ``own`` the
    controller the sweep's own choice names per dead time; a row per switched case (its index, measured
    dead time, frozen and adapting metrics, and each controller's); ``others`` the cases it did not
    switch (their frozen and adapting metrics). Each controller's drive is a frozen one from the start,
    or with ``adapting_from`` (the run's controller) the case's adapting drive from it under the sweep's
    configuration, its switch taking that controller (:func:`choosing`)."""
    rows = switched_cases(doc)
    cases = [sweep.case_of(fr) for fr, _, _ in rows]
    config = from_dict(doc["adapting"]["config"], AdaptConfig)
    if adapting_from is None:
        driven = {name: [r["metrics"] for r in sweep.run_cases(cases, c, observer=doc.get("observer"))]
                  for name, c in controllers.items()}
    else:
        driven = _adapting_drives(rows, cases, config, adapting_from, list(controllers), doc.get("observer"))
    switched = {fr["case"]["index"] for fr, _, _ in rows}
    own = {str(d): bank_name(config.bank_choice[d], config.bank_biases[d] == "offline") for d in CHOSEN}
    return {"own": own,  # the controller the sweep's own choice names per dead time
            "rows": [{"index": fr["case"]["index"], "dead": dead, "frozen": fr["metrics"], "adapting": ad["metrics"],
                      **{name: driven[name][k] for name in controllers}} for k, (fr, ad, dead) in enumerate(rows)],
            "others": [{"frozen": fr["metrics"], "adapting": ad["metrics"]} for fr, ad in
                       zip(doc["cases"], doc["adapting"]["cases"]) if fr["case"]["index"] not in switched]}


def _worse(metrics: dict, frozen: dict) -> bool:
    return made_worse({"metrics": frozen}, {"metrics": metrics})


def tally(sweeps: dict[str, dict], choice: dict[int, str]) -> list[tuple[int, int]]:
    """``(passed, worse)`` per sweep with ``choice`` (measured dead time -> controller name)."""
    out = []
    for s in sweeps.values():
        passed = sum(o["adapting"]["passed"] for o in s["others"])
        worse = sum(_worse(o["adapting"], o["frozen"]) for o in s["others"])
        for r in s["rows"]:
            m = r[choice[r["dead"]]] if r["dead"] in choice else r["adapting"]
            passed += m["passed"]
            worse += _worse(m, r["frozen"])
        out.append((passed, worse))
    return out


def ranked(sweeps: dict[str, dict], names: list[str]) -> list[tuple[int, int, tuple[str, ...], list]]:
    """Every choice of one controller per dead time of ``CHOSEN``: ``(worse, passed, choice, per sweep)``,
    fewest cases worse first, then most passing."""
    out = []
    for choice in itertools.product(names, repeat=len(CHOSEN)):
        per = tally(sweeps, dict(zip(CHOSEN, choice)))
        out.append((sum(w for _, w in per), sum(p for p, _ in per), choice, per))
    return sorted(out, key=lambda r: (r[0], -r[1]))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory (controller.json)")
    ap.add_argument("--bank", help="its bank (dhpcar bank --run RUN); needed unless --drives")
    ap.add_argument("--sweep", type=Path, nargs="*", default=[],
                    help="sweep.json files of dhpcar sweep --adapt on that bank")
    ap.add_argument("--save", type=Path, help="write the drives to this JSON file")
    ap.add_argument("--drives", type=Path, help="score the drives a --save wrote instead of driving")
    ap.add_argument("--best", type=int, default=10, help="choices printed [default: 10]")
    ap.add_argument("--adapting", action="store_true",
                    help="drive each case adapting, its switch taking each controller (about 3 min per sweep)")
    args = ap.parse_args(argv)
    if args.drives:
        sweeps = io.read_json(args.drives)
    else:
        if not (args.bank and args.sweep):
            raise SystemExit("--bank and --sweep are needed (or --drives with a file --save wrote)")
        controllers = candidates(args.run, args.bank)
        offline = TSKController.load(args.run / "controller.json") if args.adapting else None
        sweeps = {}
        for path in args.sweep:
            doc = io.read_json(path)
            own_bank = doc["adapting"]["config"].get("bank")
            if args.adapting and (own_bank is None or Path(own_bank).resolve() != Path(args.bank).resolve()):
                raise SystemExit(f"--adapting drives each case as its sweep did, with the sweep's own bank: "
                                 f"{path} switched to {own_bank}, --bank names {args.bank}")
            how = "adapting, switching to each of" if args.adapting else "with"
            print(f"{path}: driving its switched cases {how} {len(controllers)} controllers", flush=True)
            sweeps[str(path)] = drives(doc, controllers, offline)
        if args.save:
            io.write_json(args.save, sweeps)
    names = [k for k in next(iter(sweeps.values()))["rows"][0] if k.startswith("b")]
    gaps = [abs(r[s["own"][str(r["dead"])]]["max_abs_ye"] - r["adapting"]["max_abs_ye"]) for s in sweeps.values()
            for r in s["rows"] if not r["adapting"]["crashed"]]
    print(f"each sweep's own choice as driven here against the sweep's adapting drives (none with --adapting): "
          f"|max |y_e| gap| median "
          f"{np.median(gaps):.3f} m, 95 % {np.quantile(gaps, 0.95):.3f}, max {np.max(gaps):.3f} ({len(gaps)} drives)")
    for name, s in sweeps.items():
        (passed, worse), = tally({name: s}, {int(d): c for d, c in s["own"].items()})
        print(f"{name}, its own choice {s['own']}: {passed} pass, {worse} worse")
    for worse, passed, choice, per in ranked(sweeps, names)[:args.best]:
        print(f"{dict(zip(CHOSEN, choice))}: {passed} pass, {worse} worse; per sweep {per}")
    hopeless = [(name, r["index"]) for name, s in sweeps.items() for r in s["rows"]
                if all(_worse(r[n], r["frozen"]) for n in names)]
    print(f"cases every controller leaves more than 0.1 m worse than frozen: {hopeless or 'none'}")


if __name__ == "__main__":
    command_line(main)
