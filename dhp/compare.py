"""Controllers side by side on the same roads: DHP, the untuned start, scheduled LQR, and J*.

Cost ``J`` is U2 integrated over each road (``sum U dt``), in MuJoCo and on the
surrogate; ``J*`` (``dhp.optimal``) is computed on the surrogate only, warm-started
from every compared controller, so ``J* <= J`` of each of them there by construction.
Beside J* the document keeps what its trajectory does (max |y_e|, sustained lateral
acceleration, lowest speed): where the cost's optimum itself holds more than the
comfort limit, no controller that minimises the cost can be expected to hold less.
"""

from __future__ import annotations

import time
from pathlib import Path

from dhp import figures, io
from dhp.baselines import ScheduledLQR, untuned
from dhp.bicycle import BicycleParams
from dhp.fuzzy import TSKController
from dhp.optimal import optimal_cost
from dhp.record import record_run
from dhp.stages import load_surrogate, policy_of
from dhp.tune import previews_of
from dhp.validate import RoadResult, roads, validate

METRICS = ("cost", "max_abs_ye", "max_sustained_lat_acc", "min_speed")


def select_roads(quick: bool = False, names: list[str] | None = None) -> list:
    """The comparison's roads: the validation roads, or those of them named in ``names``."""
    specs = roads(quick)
    if not names:
        return specs
    known = {s.name: s for s in roads(False)}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown road(s) {', '.join(unknown)}; choose from: {', '.join(known)}")
    return [known[n] for n in names]


def controllers(dhp_controller: TSKController, params: BicycleParams) -> dict:
    return {"dhp": dhp_controller, "untuned": untuned(params), "lqr": ScheduledLQR(params)}


def compare(run_dir: Path, quick: bool = False, optimal: bool = True, progress=None, road_names=None,
            knot_time: float | None = None, max_iter: int | None = None, out: Path | None = None) -> dict:
    """Run every controller on the validation roads (or those in ``road_names``); J* on the
    surrogate (``knot_time``, ``max_iter``: its resolution; defaults 1 s and 10, 3 when
    quick); write ``out`` (default ``run_dir/comparison.json``) and a recording beside it."""
    start = time.perf_counter()
    specs = select_roads(quick, road_names)
    knot_time = 1.0 if knot_time is None else knot_time
    max_iter = (3 if quick else 10) if max_iter is None else max_iter
    out = default_output(run_dir) if out is None else out
    ctrl = TSKController.load(run_dir / "controller.json")
    surrogate = run_dir / "surrogate.json"
    params, _ = load_surrogate(surrogate if surrogate.exists() else None)
    ctrls = controllers(ctrl, params)
    results: dict[str, list[RoadResult]] = {}
    steps = len(ctrls) + (len(specs) if optimal else 0)
    done = 0
    for name, c in ctrls.items():
        results[name] = validate(c, specs, params=params)
        done += 1
        if progress is not None:
            progress(done / steps)
    table, optimal_traces = {}, {}
    for i, spec in enumerate(specs):
        row = {name: {plant: {k: res[i].metrics[plant][k] for k in (*METRICS, "crashed")}
                      for plant in ("mujoco", "surrogate")} for name, res in results.items()}
        if optimal:
            # Warm starts from the two closed-loop designs; the untuned controller's own
            # cost bounds J* too (optimising from it adds minutes and never won in trials).
            warm = {name: policy_of(ctrls[name]) for name in ("dhp", "lqr")}
            opt = optimal_cost(params, spec.track, spec.speed, warm, previews_of(ctrls["dhp"]), knot_time=knot_time,
                               max_iter=max_iter)
            untuned_wins = row["untuned"]["surrogate"]["cost"] < opt.cost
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
    doc = {"roads": table, "controllers": list(ctrls), "quick": quick, "wall_time_s": time.perf_counter() - start}
    io.write_json(out, doc)
    flat = [RoadResult(f"{name}/{r.name}", r.track, r.mujoco, r.surrogate, r.metrics,
                       beside={"optimal": optimal_traces[r.name]} if name == "dhp" and r.name in optimal_traces else {})
            for name, res in results.items() for r in res]
    record_run(out.with_suffix(".rrd"), flat, ctrl)
    if optimal_traces:
        _figure(results["dhp"], optimal_traces, figure_path(out))
    return doc


def default_output(run_dir: Path) -> Path:
    return run_dir / "comparison.json"


def figure_path(out: Path) -> Path:
    """The comparison's figure, beside its document: ``<stem>_lateral_acceleration.png``."""
    return out.with_name(f"{out.stem}_lateral_acceleration.png")


def _figure(dhp_results: list[RoadResult], optimal_traces: dict, path: Path, roads_shown: int = 3) -> Path:
    """Sustained lateral acceleration and speed of DHP (both plants) and of J*'s trajectory on
    the roads where DHP's is highest in MuJoCo."""
    ranked = sorted(dhp_results, key=lambda r: -r.metrics["mujoco"]["max_sustained_lat_acc"])[:roads_shown]
    return figures.lateral_acceleration({r.name: {"DHP, MuJoCo": r.mujoco, "DHP, surrogate": r.surrogate,
                                                  "J*, surrogate": optimal_traces[r.name]} for r in ranked}, path)


def print_comparison(console, doc: dict) -> None:
    from rich.table import Table

    names = doc["controllers"]
    table = Table(title="J (U2, integrated) in MuJoCo \\[surrogate]; max |y_e| m; sustained a_y m/s^2 "
                        "(J*: its trajectory's, on the surrogate)")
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
                         f"{m['max_abs_ye']:.2f} m, {m['max_sustained_lat_acc']:.2f}")
        if has_opt:
            o = row["optimal"]["surrogate"]
            cells.append(f"\\[{o['cost']:.2f}]\n\\[{o['max_abs_ye']:.2f} m, {o['max_sustained_lat_acc']:.2f}]")
        cells.append(f"{row['ratio_dhp_lqr_mujoco']:.2f}")
        if has_opt:
            cells.append(f"{row['ratio_dhp_optimal_surrogate']:.2f}")
        table.add_row(road, *cells)
    console.print(table)

