"""Sim-to-sim transfer: the tuned controller drives MuJoCo and the surrogate on the same roads.

Roads: the ten training curves and ``tasks.HELD_OUT_ROADS`` (other radii and
speeds, both directions, a longer road of several curves). Per road and plant:
max |y_e|, RMS y_e, max 1 s mean lateral acceleration, speed statistics, crash,
cost (U2 integrated over time); the transfer gap (MuJoCo minus surrogate) per
metric; pass/fail against the paper's criteria (|y_e| <= 1 m, sustained lateral
acceleration <= 4.5 m/s^2, no crash).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import tasks
from dhp import io
from dhp.bicycle import BicycleParams, Roads, Surrogate
from dhp.cost import PaperCost
from dhp.critic import TSKCritic
from dhp.fuzzy import TSKController
from dhp.metrics import road_metrics
from dhp.rollout import Trace, drive, drive_surrogate
from dhp.stages import policy_of
from dhp.tune import previews_of
from tasks.driving import CONTROL_TIMESTEP

GAP_METRICS = ("max_abs_ye", "rms_ye", "max_sustained_lat_acc", "mean_speed", "cost")


@dataclass
class RoadResult:
    name: str
    track: object
    mujoco: Trace
    surrogate: Trace
    metrics: dict
    beside: dict = field(default_factory=dict)  # more surrogate traces to show with these (name -> Trace)


def roads(quick: bool = False):
    """The validation roads: training curves then held-out roads (a subset when quick)."""
    if quick:
        return [tasks.TRAINING_CURVES[0], tasks.TRAINING_CURVES[9], tasks.HELD_OUT_ROADS[-1]]
    return [*tasks.TRAINING_CURVES, *tasks.HELD_OUT_ROADS]


def _surrogate_params(controller: TSKController) -> BicycleParams:
    trained = controller.metadata.get("trained_on", {})
    return BicycleParams.from_dict(trained["params"]) if "params" in trained else BicycleParams()


def validate(controller: TSKController, road_specs, tyres: str = "magic_formula", cost: str = "U2",
             previews: dict | None = None, params: BicycleParams | None = None,
             progress=None) -> list[RoadResult]:
    """Drive every road in MuJoCo and on the surrogate; metrics and traces per road.
    ``previews`` (look-aheads) default to the controller's tuning config."""
    previews = previews_of(controller) if previews is None else previews
    params = params or _surrogate_params(controller)
    sur = Surrogate(params, Roads([r.track for r in road_specs], np.arange(len(road_specs))),
                    [r.speed for r in road_specs], **previews)
    sur_traces = drive_surrogate(sur, policy_of(controller), PaperCost(cost),
                                 max_time=max(2.5 * r.track.length / r.speed + 10.0 for r in road_specs))
    policy = policy_of(controller)
    results = []
    for i, (spec, sur_trace) in enumerate(zip(road_specs, sur_traces)):
        env = tasks.load("drive", track=spec.track, speed=spec.speed, cost=cost, tyres=tyres, **previews)
        mj_trace = drive(env, lambda obs: policy(obs["state"][None], obs["road"][None])[0])
        m_mj = road_metrics(mj_trace, CONTROL_TIMESTEP)
        m_sur = road_metrics(sur_trace, CONTROL_TIMESTEP)
        results.append(RoadResult(spec.name, spec.track, mj_trace, sur_trace, {
            "nominal_speed": spec.speed,
            "held_out": spec.name.startswith("held_"),
            "mujoco": m_mj,
            "surrogate": m_sur,
            "gap": {k: m_mj[k] - m_sur[k] for k in GAP_METRICS},
            "passed": m_mj["passed"],
        }))
        if progress is not None:
            progress((i + 1) / len(road_specs))
    return results


def validate_stage(controller: TSKController, out: Path, tyres: str = "magic_formula", quick: bool = False,
                   training_curves: dict | None = None, progress=None) -> list[RoadResult]:
    """Validate, write ``metrics.json`` and record ``run.rrd``."""
    from dhp.record import record_run

    start = time.perf_counter()
    results = validate(controller, roads(quick), tyres=tyres, progress=progress)
    wall = time.perf_counter() - start
    metrics = {
        "validation": {r.name: r.metrics for r in results},
        "summary": summarise(results),
        "training": controller.metadata.get("training", {}),
        "validation_wall_time_s": wall,
        "tyres": tyres,
    }
    io.write_json(out / "metrics.json", metrics)
    record_run(out / "run.rrd", results, controller, TSKCritic.from_metadata(controller.metadata),
               training_curves)
    return results


def summarise(results: list[RoadResult]) -> dict:
    mj = [r.metrics["mujoco"] for r in results]
    return {
        "roads": len(results),
        "passed": int(sum(r.metrics["passed"] for r in results)),
        "crashes": int(sum(m["crashed"] for m in mj)),
        "worst_max_abs_ye": float(max(m["max_abs_ye"] for m in mj)),
        "worst_sustained_lat_acc": float(max(m["max_sustained_lat_acc"] for m in mj)),
    }


def print_validation(console, results: list[RoadResult]) -> None:
    from dhp.tables import table as make_table

    table = make_table("Validation: tuned controller in MuJoCo (surrogate in brackets)",
                       ("road", "max |y_e| m", "rms y_e m", "sust. a_y m/s^2", "U2 steady a_y", "mean v m/s",
                        "status", "pass"))
    for r in results:
        m, s = r.metrics["mujoco"], r.metrics["surrogate"]
        table.add_row(r.name, f"{m['max_abs_ye']:.2f} ({s['max_abs_ye']:.2f})",
                      f"{m['rms_ye']:.2f} ({s['rms_ye']:.2f})",
                      f"{m['max_sustained_lat_acc']:.2f} ({s['max_sustained_lat_acc']:.2f})",
                      f"{m['u2_steady_lat_acc']:.2f}", f"{m['mean_speed']:.1f} ({s['mean_speed']:.1f})", m["status"],
                      "yes" if r.metrics["passed"] else "no")
    console.print(table)
