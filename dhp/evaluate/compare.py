"""Controllers side by side on the same roads: DHP, the untuned start, scheduled LQR, and J*.

Cost ``J`` is U2 integrated over each road (``sum U dt``), in MuJoCo and on the
surrogate; ``J*`` (``dhp.evaluate.optimal``) is computed on the surrogate only, warm-started
from every compared controller, so ``J* <= J`` of each of them there by construction.
Beside J* the document keeps what its trajectory does (max |y_e|, sustained lateral
acceleration, lowest speed): where the cost's optimum itself holds more than the
comfort limit, no controller that minimises the cost can be expected to hold less.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import tasks
from dhp.evaluate.baselines import ScheduledLQR, untuned
from dhp.evaluate.optimal import optimal_cost
from dhp.evaluate.validate import DEFAULT_TAGS, RoadResult, mujoco_summary, roads, validate
from dhp.learn.fuzzy import TSKController
from dhp.surrogate.bicycle import BicycleParams
from tasks import vehicles
from tasks.road_files import load_road

METRICS = ("cost", "max_abs_ye", "max_sustained_lat_acc", "min_speed")
GOAL_METRICS = ("lat_acc_over_u2_steady", "meets_envelope_goal")  # the envelope goal's, MuJoCo and surrogate
# Issue 16's line on every road: J_DHP <= LQR_J_FACTOR J_LQR + LQR_J_MARGIN in MuJoCo (no road where DHP
# slows for nothing)
LQR_J_FACTOR, LQR_J_MARGIN = 2.0, 0.1


def over_lqr_line(j_dhp: float, j_lqr: float) -> bool:
    """Whether DHP's J on a road is over the LQR's line, ``LQR_J_FACTOR J_LQR + LQR_J_MARGIN``."""
    return j_dhp > LQR_J_FACTOR * j_lqr + LQR_J_MARGIN


def summarise(table: dict, names: list[str]) -> dict:
    """Per controller over the roads of a comparison (MuJoCo): the validation's figures
    (``dhp.evaluate.validate.mujoco_summary``: crashes, roads on the envelope goal, the worst max
    |y_e|, sustained a_y and a_y above U2's steady level, the summed J); and the roads where DHP's J
    is over the LQR's line (``LQR_J_FACTOR J_LQR + LQR_J_MARGIN``)."""
    out = {name: mujoco_summary([row[name]["mujoco"] for row in table.values()]) for name in names}
    over = [road for road, row in table.items()
            if over_lqr_line(row["dhp"]["mujoco"]["cost"], row["lqr"]["mujoco"]["cost"])]
    return {"controllers": out, "dhp_over_lqr_line": over,
            "lqr_line": {"factor": LQR_J_FACTOR, "margin": LQR_J_MARGIN}}


def select_roads(quick: bool = False, names: list[str] | None = None, tags: tuple[str, ...] = DEFAULT_TAGS) -> list:
    """The comparison's roads: the registered roads of ``tags`` (the validation roads), or those
    named in ``names`` (registered roads, or road files ``*.json`` / ``*.csv`` with their own speed)."""
    if not names:
        return roads(quick, tags)
    return [load_road(n).spec if n.lower().endswith((".json", ".csv")) else tasks.road(n) for n in names]


def controllers(dhp_controller: TSKController, params: BicycleParams) -> dict:
    return {"dhp": dhp_controller, "untuned": untuned(params), "lqr": ScheduledLQR(params)}


@dataclass
class Comparison:
    doc: dict  # what comparison.json holds
    results: dict  # controller name -> list[RoadResult]
    optimal_traces: dict  # road name -> J*'s trajectory (a surrogate Trace)

    def flat_results(self) -> list[RoadResult]:
        """Every controller's road results as one list named ``<controller>/<road>``, DHP's with
        J*'s trajectory beside it (what the comparison's recording shows)."""
        return [RoadResult(f"{name}/{r.name}", r.track, r.mujoco, r.surrogate, r.metrics,
                           beside={"optimal": self.optimal_traces[r.name]}
                           if name == "dhp" and r.name in self.optimal_traces else {}, group=name)
                for name, res in self.results.items() for r in res]


def untuned_bounds_optimum(untuned: dict, optimum: float) -> bool:
    """Whether the untuned controller's surrogate drive (its metrics) stands for J*: it costs less
    than the optimiser's best and it drove the whole road. A crashed drive ends early and stops
    accruing cost, so its J is not a trajectory's J over the road and never stands for J*."""
    return not untuned["crashed"] and untuned["cost"] < optimum


def compare(ctrl: TSKController, params: BicycleParams, quick: bool = False, optimal: bool = True, progress=None,
            road_names=None, knot_time: float | None = None, max_iter: int | None = None,
            tags: tuple[str, ...] = DEFAULT_TAGS, vehicle=None, workers: int = 1) -> Comparison:
    """Run every controller on the validation roads (or those in ``road_names``) in the MuJoCo car
    ``vehicle`` (default: the one DHP's surrogate was identified on); J* on the
    surrogate ``params`` (``knot_time``, ``max_iter``: its resolution; defaults 1 s and 10, 3
    when quick)."""
    car = ctrl.vehicle if vehicle is None else vehicle
    start = time.perf_counter()
    specs = select_roads(quick, road_names, tags)
    knot_time = 1.0 if knot_time is None else knot_time
    max_iter = (3 if quick else 10) if max_iter is None else max_iter
    ctrls = controllers(ctrl, params)
    results: dict[str, list[RoadResult]] = {}
    steps = len(ctrls) + (len(specs) if optimal else 0)
    done = 0
    for name, c in ctrls.items():
        results[name] = validate(c, specs, params=params, vehicle=car, workers=workers)  # the same car for all
        done += 1
        if progress is not None:
            progress(done / steps)
    table, optimal_traces = {}, {}
    for i, spec in enumerate(specs):
        row = {name: {plant: {k: res[i].metrics[plant][k] for k in (*METRICS, "crashed", *GOAL_METRICS)}
                      for plant in ("mujoco", "surrogate")} for name, res in results.items()}
        if optimal:
            # Warm starts from the two closed-loop designs; the untuned controller's own
            # cost bounds J* too (optimising from it adds minutes and never won in trials).
            warm = {name: ctrls[name].policy for name in ("dhp", "lqr")}
            opt = optimal_cost(params, spec.track, spec.speed, warm, ctrls["dhp"].previews, knot_time=knot_time,
                               max_iter=max_iter)
            untuned_wins = untuned_bounds_optimum(row["untuned"]["surrogate"], opt.cost)
            best = {k: (row["untuned"]["surrogate"] if untuned_wins else opt.metrics)[k] for k in METRICS}
            row["optimal"] = {"surrogate": {**best, "from": "untuned" if untuned_wins else opt.best},
                              "warm_start_costs": opt.warm_start_costs, "optimised_costs": opt.optimised_costs,
                              "knot_time": knot_time, "iterations": opt.iterations}
            optimal_traces[spec.name] = results["untuned"][i].surrogate if untuned_wins else opt.trace
            done += 1
            if progress is not None:
                progress(done / steps)
        for plant in ("mujoco", "surrogate"):
            j = {name: row[name][plant]["cost"] for name in ctrls}
            row[f"ratio_dhp_lqr_{plant}"] = j["dhp"] / max(j["lqr"], 1e-12)
        if optimal:
            row["ratio_dhp_optimal_surrogate"] = row["dhp"]["surrogate"]["cost"] / max(row["optimal"]["surrogate"]
                                                                                        ["cost"], 1e-12)
        table[spec.name] = row
    doc = {"roads": table, "controllers": list(ctrls), "summary": summarise(table, list(ctrls)), "quick": quick,
           "vehicle": vehicles.vehicle(car).to_dict(), "wall_time_s": time.perf_counter() - start}
    return Comparison(doc, results, optimal_traces)
