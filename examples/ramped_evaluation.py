"""The lateral-acceleration goal on the evaluation set with curvature-continuous transitions: the
same 40 roads (the same seeds and cells), their curvature ramped over ``--transition-time`` seconds
between pieces instead of stepping, driven in MuJoCo by the run's controller and the scheduled LQR.

    python -m examples.ramped_evaluation --run logs/<run-id> [--transition-time 0 1.0] [--optimal eval_37 ...]

Prints, per transition time, how many roads each holds within U2's steady level + 0.2 m/s² (the
issue's goal), the worst excess, crashes, ΣJ and the roads over the J line (J_DHP > 2 J_LQR + 0.1);
with ``--optimal`` J* (the best U2 trajectory found on the surrogate, 1 s knots, 10 iterations;
about a minute per road) and its own sustained a_y on the named roads. Why (docs/TUNING.md, the envelope
section's "The two goals conflict on gentle roads"): on the roads as generated, with curvature
steps, the LQR meets the goal on 20 of 40 and U2's own optimum misses it on five of eight; this
tells the road's step from the controller and from the cost.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dhp.evaluate.baselines import ScheduledLQR
from dhp.evaluate.compare import over_lqr_line
from dhp.evaluate.optimal import optimal_cost
from dhp.evaluate.validate import validate
from dhp.learn.fuzzy import TSKController
from tasks.criteria import LAT_ACC_TOLERANCE
from tasks.generator import Envelope, evaluation_roads


def drive(drivers: dict, specs, previews: dict, params, workers: int = 2) -> dict:
    """MuJoCo metrics per road: ``{name: {road: metrics}}`` for each of ``drivers``."""
    return {name: {r.name: r.metrics["mujoco"] for r in validate(c, specs, previews=previews, params=params,
                                                                 workers=workers)}
            for name, c in drivers.items()}


def on_goal(metrics: dict) -> bool:
    """The goal's a_y half: sustained a_y at most ``LAT_ACC_TOLERANCE`` above U2's steady level."""
    return metrics["lat_acc_over_u2_steady"] <= LAT_ACC_TOLERANCE


def summary(drives: dict) -> str:
    dhp, lqr = drives["dhp"], drives["lqr"]
    parts = []
    for name, roads in drives.items():
        on = sum(on_goal(m) for m in roads.values())
        worst = max(m["lat_acc_over_u2_steady"] for m in roads.values())
        crashes, total = sum(m["crashed"] for m in roads.values()), sum(m["cost"] for m in roads.values())
        parts.append(f"{name.upper()} {on} of {len(roads)} on the a_y goal (worst {worst:+.2f}), {crashes} crashes, "
                     f"ΣJ {total:.1f}")
    line = [k for k in dhp if over_lqr_line(dhp[k]["cost"], lqr[k]["cost"])]
    off = ", ".join(f"{k} {dhp[k]['lat_acc_over_u2_steady']:+.2f} (LQR {lqr[k]['lat_acc_over_u2_steady']:+.2f})"
                    for k in dhp if not on_goal(dhp[k]))
    return "; ".join(parts) + f"; over the J line: {', '.join(line) or 'none'}\n  DHP off the goal: {off or 'none'}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory (controller.json)")
    ap.add_argument("--transition-time", type=float, nargs="+", default=[0.0, 1.0],
                    help="seconds of curvature ramp between pieces (0: the registered set's steps)")
    ap.add_argument("--optimal", nargs="*", default=[], help="evaluation roads (name prefixes) to find J* on")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    for t in args.transition_time:
        try:
            Envelope(transition_time=t)  # refused with the allowed range before any driving
        except ValueError as e:
            ap.error(str(e))
    if not (args.run / "controller.json").is_file():
        ap.error(f"{args.run / 'controller.json'}: no such file (a run directory: dhpcar run writes one)")
    ctrl = TSKController.load(args.run / "controller.json")
    params = ctrl.surrogate_params()
    drivers = {"dhp": ctrl, "lqr": ScheduledLQR(params)}
    for t in args.transition_time:
        specs = evaluation_roads(Envelope(transition_time=t))
        print(f"transition {t:g} s: {summary(drive(drivers, specs, ctrl.previews, params, args.workers))}",
              flush=True)
        for spec in specs:
            if not any(spec.name.startswith(p) for p in args.optimal):
                continue
            o = optimal_cost(params, spec.track, spec.speed, {name: c.policy for name, c in drivers.items()},
                             previews=ctrl.previews, knot_time=1.0, max_iter=10)
            print(f"  J* on {spec.name}: {o.cost:.2f}, its sustained a_y {o.metrics['max_sustained_lat_acc']:.2f} "
                  f"({o.metrics['lat_acc_over_u2_steady']:+.2f} over U2's steady level)", flush=True)


if __name__ == "__main__":
    main()
