"""Controllers side by side on the same roads: DHP, the untuned start, scheduled LQR, and J*.

Cost ``J`` is U2 integrated over each road (``sum U dt``), in MuJoCo and on the
surrogate; ``J*`` (``dhp.optimal``) is computed on the surrogate only, warm-started
from every compared controller, so ``J* <= J`` of each of them there by construction.
"""

from __future__ import annotations

import time
from pathlib import Path

from dhp import io
from dhp.baselines import ScheduledLQR, untuned
from dhp.bicycle import BicycleParams
from dhp.fuzzy import TSKController
from dhp.optimal import optimal_cost
from dhp.record import record_run
from dhp.stages import load_surrogate, policy_of
from dhp.tune import previews_of
from dhp.validate import RoadResult, roads, validate

METRICS = ("cost", "max_abs_ye", "max_sustained_lat_acc")


def controllers(dhp_controller: TSKController, params: BicycleParams) -> dict:
    return {"dhp": dhp_controller, "untuned": untuned(params), "lqr": ScheduledLQR(params)}


def compare(run_dir: Path, quick: bool = False, optimal: bool = True, progress=None) -> dict:
    """Run every controller on the validation roads; J* on the surrogate; write the results."""
    start = time.perf_counter()
    ctrl = TSKController.load(run_dir / "controller.json")
    surrogate = run_dir / "surrogate.json"
    params, _ = load_surrogate(surrogate if surrogate.exists() else None)
    specs = roads(quick)
    ctrls = controllers(ctrl, params)
    results: dict[str, list[RoadResult]] = {}
    steps = len(ctrls) + (len(specs) if optimal else 0)
    done = 0
    for name, c in ctrls.items():
        results[name] = validate(c, specs, params=params)
        done += 1
        if progress is not None:
            progress(done / steps)
    table = {}
    for i, spec in enumerate(specs):
        row = {name: {plant: {k: res[i].metrics[plant][k] for k in (*METRICS, "crashed")}
                      for plant in ("mujoco", "surrogate")} for name, res in results.items()}
        if optimal:
            # Warm starts from the two closed-loop designs; the untuned controller's own
            # cost bounds J* too (optimising from it adds minutes and never won in trials).
            warm = {name: policy_of(ctrls[name]) for name in ("dhp", "lqr")}
            opt = optimal_cost(params, spec.track, spec.speed, warm, previews_of(ctrls["dhp"]), knot_time=1.0,
                               max_iter=3 if quick else 10)
            j_star = min(opt.cost, row["untuned"]["surrogate"]["cost"])
            row["optimal"] = {"surrogate": {"cost": j_star}, "warm_start_costs": opt.warm_start_costs,
                              "optimised_costs": opt.optimised_costs}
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
    doc = {"roads": table, "controllers": list(ctrls), "quick": quick, "wall_time_s": time.perf_counter() - start}
    io.write_json(run_dir / "comparison.json", doc)
    flat = [RoadResult(f"{name}/{r.name}", r.track, r.mujoco, r.surrogate, r.metrics)
            for name, res in results.items() for r in res]
    record_run(run_dir / "comparison.rrd", flat, ctrl)
    return doc


def print_comparison(console, doc: dict) -> None:
    from rich.table import Table

    names = doc["controllers"]
    table = Table(title="J (U2, integrated) in MuJoCo \\[surrogate]; max |y_e| m; sustained a_y m/s^2")
    table.add_column("road")
    for n in names:
        table.add_column(n, justify="right")
    has_opt = any("optimal" in r for r in doc["roads"].values())
    if has_opt:
        table.add_column("J* \\[surrogate]", justify="right")
    table.add_column("J_dhp/J_lqr", justify="right")
    if has_opt:
        table.add_column("J_dhp/J*", justify="right")
    for road, row in doc["roads"].items():
        cells = []
        for n in names:
            m, s = row[n]["mujoco"], row[n]["surrogate"]
            cells.append(f"{m['cost']:.2f} \\[{s['cost']:.2f}]\n"
                         f"{m['max_abs_ye']:.2f} m, {m['max_sustained_lat_acc']:.1f}")
        if has_opt:
            cells.append(f"\\[{row['optimal']['surrogate']['cost']:.2f}]")
        cells.append(f"{row['ratio_dhp_lqr_mujoco']:.2f}")
        if has_opt:
            cells.append(f"{row['ratio_dhp_optimal_surrogate']:.2f}")
        table.add_row(road, *cells)
    console.print(table)

