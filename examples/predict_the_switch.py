"""Could a prediction decide a bank switch? The surrogate told each switched case's car, against MuJoCo.

Every case an adapting sweep switched to its bank, driven again on the surrogate told the case's car
(its tyre grip, mass, the dead time the drive measured and the drive delay, whole periods; with
``--cg`` its CG shift too) by the run's controller and by the controller the switch took; then the
rule "switch only where the surrogate predicts the bank's max |y_e| below the frozen one's plus a
margin" scored against what MuJoCo measured, frozen and adapting, on the same cases.

    python -m examples.predict_the_switch --run RUN --sweep SWEEP/sweep.json [SWEEP2/sweep.json ...]

The sweeps must be ``dhpcar sweep --adapt --adapt-set bank=...`` runs of RUN's controller (their
adapting config names the bank, its choice and biases). A case the rule does not switch is scored by
the frozen drive (without a switch the adapting drive goes on with the offline gains). Not told: the
sensor noise and the gusts (nor, without ``--cg``, the CG shift). About 1 s per switched case.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

from dhp import io
from dhp.app.config import from_dict
from dhp.evaluate.adapt import AdaptConfig, bank_controller, measured_dead_time
from dhp.evaluate.metrics import road_metrics
from dhp.evaluate.stress import Stress, stressed_drives
from dhp.evaluate.sweep import WORSE_BY, made_worse
from dhp.learn.fuzzy import TSKController
from examples import command_line
from tasks import road
from tasks.interface import CONTROL_TIMESTEP

MARGINS = (0.0, 0.1, 0.2)  # m: the rule's margins scored


@dataclass(frozen=True)
class Switched:
    """One switched case: what the surrogate predicts and what MuJoCo measured (max |y_e|, m; inf: crashed)."""

    sweep: str
    index: int
    friction: float
    dead_time: int  # periods, as the drive measured it
    predicted_frozen: float
    predicted_bank: float
    frozen: float
    adapting: float
    frozen_passed: bool
    adapting_passed: bool
    made_worse: bool  # adapting more than WORSE_BY worse than frozen (the sweep's rule)


def worst(metrics: dict) -> float:
    """A drive's max |y_e|, infinite where it crashed."""
    return math.inf if metrics["crashed"] else float(metrics["max_abs_ye"])


def switched_cases(doc: dict) -> list[tuple[dict, dict, int]]:
    """A sweep.json's bank-switched cases: ``(frozen case, adapting case, measured dead time)``."""
    frozen = {c["case"]["index"]: c for c in doc["cases"]}
    out = []
    for c in doc.get("adapting", {}).get("cases", []):
        for event in c["adapted"]["events"]:
            dead = measured_dead_time(event)
            if event["kind"] == "switched" and dead is not None:
                out.append((frozen[c["case"]["index"]], c, dead))
    return out


def predict(doc: dict, name: str, offline: TSKController, told_cg: bool = False) -> list[Switched]:
    """Every switched case of one sweep.json, predicted on ``offline``'s surrogate (told the case's CG
    shift too with ``told_cg``)."""
    config = from_dict(doc["adapting"]["config"], AdaptConfig)
    params = offline.surrogate_params()
    rows = []
    for fr, ad, dead in switched_cases(doc):
        case = fr["case"]
        stress = Stress(friction=case["friction"], mass_scale=case["mass_scale"], steer_delay=dead,
                        drive_delay=int(round(case["drive_delay"] / CONTROL_TIMESTEP)),
                        cg_shift=case["cg_shift"] if told_cg else 0.0)
        bank, _ = bank_controller(config, dead, offline)
        predicted = [worst(road_metrics(stressed_drives(c, params, offline.previews, [road(case["road"])],
                                                        stress)[0], CONTROL_TIMESTEP)) for c in (offline, bank)]
        rows.append(Switched(name, case["index"], case["friction"], dead, *predicted, worst(fr["metrics"]),
                             worst(ad["metrics"]), fr["metrics"]["passed"], ad["metrics"]["passed"],
                             made_worse(fr, ad)))
    return rows


def score(rows: list[Switched], margin: float) -> dict:
    """The rule at ``margin`` on ``rows``: cases switched, passed, and made worse than frozen."""
    picks = [r.predicted_bank < r.predicted_frozen + margin for r in rows]
    return {"switched": sum(picks),
            "passed": sum(r.adapting_passed if p else r.frozen_passed for r, p in zip(rows, picks)),
            "worse": sum(p and r.made_worse for r, p in zip(rows, picks))}


def crash_table(rows: list[Switched]) -> dict[tuple[bool, bool], int]:
    """``(predicted frozen crash, MuJoCo frozen crash) -> cases``."""
    table = {(p, m): 0 for p in (True, False) for m in (True, False)}
    for r in rows:
        table[(math.isinf(r.predicted_frozen), math.isinf(r.frozen))] += 1
    return table


def _ye(x: float) -> str:
    return "  crash" if math.isinf(x) else f"{x:7.2f}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory (controller.json)")
    ap.add_argument("--sweep", type=Path, nargs="+", required=True, help="sweep.json files of dhpcar sweep --adapt")
    ap.add_argument("--all", action="store_true", help="print every switched case, not only those made worse")
    ap.add_argument("--cg", action="store_true", help="tell the surrogate each case's CG shift too")
    args = ap.parse_args(argv)
    offline = TSKController.load(args.run / "controller.json")
    rows = []
    for path in args.sweep:
        doc = io.read_json(path)
        if not doc.get("adapting", {}).get("config", {}).get("bank"):
            raise SystemExit(f"{path}: not an adapting sweep with a bank (dhpcar sweep --adapt --adapt-set bank=DIR)")
        rows += predict(doc, str(path), offline, told_cg=args.cg)
    if not rows:
        raise SystemExit("no case of these sweeps switched to the bank")
    print("sweep / case / grip / dead time (periods) / max |y_e| m: predicted frozen, bank; MuJoCo frozen, adapting")
    for r in rows:
        if args.all or r.made_worse:
            print(f"{r.sweep} {r.index:4d} {r.friction:5.2f} {r.dead_time:2d} {_ye(r.predicted_frozen)} "
                  f"{_ye(r.predicted_bank)}   {_ye(r.frozen)} {_ye(r.adapting)}")
    table = crash_table(rows)
    print(f"\n{len(rows)} switched cases. Frozen crashes, predicted / MuJoCo: both {table[(True, True)]}, "
          f"neither {table[(False, False)]}, predicted only {table[(True, False)]}, "
          f"MuJoCo only {table[(False, True)]}")
    print(f"always switch (the sweep): {sum(r.adapting_passed for r in rows)} pass, "
          f"{sum(r.made_worse for r in rows)} worse by > {WORSE_BY} m; "
          f"never switch: {sum(r.frozen_passed for r in rows)} pass")
    for margin in MARGINS:
        s = score(rows, margin)
        print(f"switch where predicted bank < frozen + {margin:.1f} m: {s['switched']} switched, "
              f"{s['passed']} pass, {s['worse']} worse by > {WORSE_BY} m")


if __name__ == "__main__":
    command_line(main)
