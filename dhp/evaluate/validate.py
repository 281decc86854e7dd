"""Sim-to-sim transfer: the tuned controller drives MuJoCo and the surrogate on the same roads.

Roads: the ten training curves and ``tasks.HELD_OUT_ROADS`` (other radii and
speeds, both directions, a longer road of several curves). Per road and plant:
max |y_e|, RMS y_e, max 1 s mean lateral acceleration, speed statistics, crash,
cost (U2 integrated over time); the transfer gap (MuJoCo minus surrogate) per
metric; pass/fail against the paper's criteria (|y_e| <= 1 m, sustained lateral
acceleration <= 4.5 m/s^2, no crash).
"""

from __future__ import annotations

import copy
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

import tasks
from dhp.evaluate.metrics import road_metrics
from dhp.evaluate.rollout import Camera, Trace, drive_many, drive_surrogate
from dhp.learn.cost import PaperCost
from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate
from tasks import vehicles
from tasks.interface import CONTROL_TIMESTEP

GAP_METRICS = ("max_abs_ye", "rms_ye", "max_sustained_lat_acc", "mean_speed", "cost")


@dataclass
class RoadResult:
    name: str
    track: object
    mujoco: Trace
    surrogate: Trace
    metrics: dict
    beside: dict = field(default_factory=dict)  # more surrogate traces to show with these (name -> Trace)
    group: str = "roads"  # what the recording groups it under (its tab)
    # more signals to plot: name -> (time (T,), values (T,)), sharing one view, or (time, values, a view's
    # name) in a view of their own
    series: dict = field(default_factory=dict)


QUICK_ROADS = ("s_curve_01", "s_curve_10", "held_multi_curve_v30")


DEFAULT_TAGS = ("training", "held_out")


def roads(quick: bool = False, tags: tuple[str, ...] = DEFAULT_TAGS) -> list:
    """The validation roads: the registered roads of ``tags`` in order (by default the training
    curves then the held-out roads; ``QUICK_ROADS`` of them when quick)."""
    if quick:
        return [tasks.road(name) for name in QUICK_ROADS]
    return [spec for tag in tags for spec in tasks.roads(tag)]


def mujoco_env(spec, cost: str, tyres: str, car, previews: dict):
    """The MuJoCo task of one validation road."""
    return tasks.load("drive", track=spec.track, speed=spec.speed, cost=cost, tyres=tyres, vehicle=car, **previews)


def batch_policy(controller, cars: int = 1):
    """``controller`` as :func:`~dhp.evaluate.rollout.drive_many`'s policy for ``cars`` cars: its
    ``policy(R, road)`` on every car's R and road at once, or (a controller that wants the whole
    observation, :mod:`dhp.evaluate.policies`: anyone's, which may keep state between calls)
    a copy of it per car (``copy.deepcopy``), each acting on its own car's observations only."""
    if getattr(controller, "wants_observation", False):
        own = [copy.deepcopy(controller) for _ in range(cars)]
        return lambda observations, which: [own[i].act(obs) for i, obs in zip(which, observations)]
    policy = controller.policy

    def act(observations, cars):
        return policy(np.array([obs["state"] for obs in observations]), np.array([obs["road"] for obs in observations]))
    return act


def drive_mujoco(controller, spec, cost: str, tyres: str, car, previews: dict, camera: Camera | None = None) -> Trace:
    """One road driven in MuJoCo by ``controller``."""
    return drive_many_mujoco(controller, [spec], cost, tyres, car, previews, camera)[0]


def drive_many_mujoco(controller, road_specs, cost: str, tyres: str, car, previews: dict,
                      camera: Camera | None = None, threads: int = 1, progress=None) -> list[Trace]:
    """The roads driven in MuJoCo by ``controller`` together (:func:`~dhp.evaluate.rollout.drive_many`:
    one batched controller call per control step, the physics on ``threads`` threads); a
    process pool's unit of work in :func:`validate`."""
    envs = [mujoco_env(spec, cost, tyres, car, previews) for spec in road_specs]
    return drive_many(envs, batch_policy(controller, len(envs)), camera=camera, threads=threads, progress=progress)


POOL_ROADS = 6  # fewer roads drive in one process (their physics on threads): a worker's start costs more


def mujoco_traces(controller, road_specs, cost, tyres, car, previews, camera, workers, progress):
    """The roads' MuJoCo traces in order. ``workers`` <= 1, or fewer than ``POOL_ROADS`` roads:
    all of them as one batch in this process (the physics on ``workers`` threads). Otherwise
    the roads are split between ``workers`` processes, each driving its share as a batch (the
    task's Python per car costs as much as the physics: processes give 1.6x on two cores where
    threads give 1.15x, docs/SPEED.md). With a camera the processes are spawned, not forked:
    a forked child's first offscreen (EGL) context can hang on the one its parent holds. The
    same traces and frames either way: every drive is deterministic and its own."""
    if workers <= 1 or len(road_specs) < POOL_ROADS:
        return drive_many_mujoco(controller, road_specs, cost, tyres, car, previews, camera, threads=workers,
                                 progress=progress)
    shares = [list(range(k, len(road_specs), workers)) for k in range(workers)]
    traces = [None] * len(road_specs)
    context = multiprocessing.get_context("spawn") if camera is not None else None
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(drive_many_mujoco, controller, [road_specs[i] for i in share], cost, tyres, car,
                               previews, camera) for share in shares]
        for share, future in zip(shares, futures):
            for i, trace in zip(share, future.result()):
                traces[i] = trace
            if progress is not None:
                progress(sum(t is not None for t in traces) / len(traces))
    return traces


def validate(controller, road_specs, tyres: str = "magic_formula", cost: str = "U2",
             previews: dict | None = None, params: BicycleParams | None = None,
             progress=None, camera: Camera | None = None, vehicle=None, workers: int = 1) -> list[RoadResult]:
    """Drive every road in MuJoCo and on the surrogate; metrics and traces per road.

    ``controller`` has ``policy(R, road)`` and ``previews`` (a :class:`~dhp.learn.fuzzy.TSKController`
    or a baseline); ``previews`` and ``params`` default to the controller's own (its look-aheads,
    the surrogate it was tuned on, the car it was identified on: ``vehicle``, a name, file or
    ``tasks.vehicles.Vehicle``, else the controller's ``vehicle``, else the paper's car). With
    ``camera`` the MuJoCo traces keep its frames. The MuJoCo roads drive as batches
    (:func:`drive_many_mujoco`); ``workers`` > 1 splits them between that many processes (a
    few roads: their physics on that many threads); the results are the same (with a camera
    the processes are spawned, so a script that calls this must guard its entry point with
    ``if __name__ == "__main__":``)."""
    previews = controller.previews if previews is None else previews
    car = vehicles.vehicle(vehicle if vehicle is not None else getattr(controller, "vehicle", vehicles.PAPER))
    params = params or controller.surrogate_params()
    sur = Surrogate(params, Roads([r.track for r in road_specs], np.arange(len(road_specs))),
                    [r.speed for r in road_specs], **previews)
    policy = controller.policy
    sur_traces = drive_surrogate(sur, policy, PaperCost(cost),
                                 max_time=max(2.5 * r.track.length / r.speed + 10.0 for r in road_specs))
    results = []
    mj_traces = mujoco_traces(controller, road_specs, cost, tyres, car, previews, camera, workers, progress)
    for spec, sur_trace, mj_trace in zip(road_specs, sur_traces, mj_traces):
        m_mj = road_metrics(mj_trace, CONTROL_TIMESTEP)
        m_sur = road_metrics(sur_trace, CONTROL_TIMESTEP)
        tags = tasks.tags_of(spec.name)
        results.append(RoadResult(spec.name, spec.track, mj_trace, sur_trace, {
            "nominal_speed": spec.speed,
            "held_out": "held_out" in tags,
            "mujoco": m_mj,
            "surrogate": m_sur,
            "gap": {k: m_mj[k] - m_sur[k] for k in GAP_METRICS},
            "passed": m_mj["passed"],
        }, group=f"{tags[0].replace('_', '-')} roads" if tags else "roads"))
    return results


def summarise(results: list[RoadResult]) -> dict:
    """Figures over all roads, and the same per group (training, held-out, evaluation roads)."""
    summary = _summary(results)
    groups = {}
    for r in results:
        groups.setdefault(r.group, []).append(r)
    if len(groups) > 1:
        summary["groups"] = {name: _summary(rs) for name, rs in groups.items()}
    return summary


def _summary(results: list[RoadResult]) -> dict:
    figures = mujoco_summary([r.metrics["mujoco"] for r in results])
    return {"roads": figures.pop("roads"), "passed": int(sum(r.metrics["passed"] for r in results)), **figures}


def mujoco_summary(mj: list[dict]) -> dict:
    """Figures over roads' MuJoCo metrics (``dhp.evaluate.metrics.road_metrics``): roads, roads on
    the envelope goal, crashes, the worst max |y_e|, sustained a_y and a_y above U2's steady level,
    and the summed J."""
    return {
        "roads": len(mj),
        "meet_envelope_goal": int(sum(m["meets_envelope_goal"] for m in mj)),
        "crashes": int(sum(m["crashed"] for m in mj)),
        "worst_max_abs_ye": float(max(m["max_abs_ye"] for m in mj)),
        "worst_sustained_lat_acc": float(max(m["max_sustained_lat_acc"] for m in mj)),
        "worst_lat_acc_over_u2_steady": float(max(m["lat_acc_over_u2_steady"] for m in mj)),
        "total_cost": float(sum(m["cost"] for m in mj)),
    }
