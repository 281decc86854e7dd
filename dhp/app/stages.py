"""Pipeline stages as functions of files: each reads what an earlier stage wrote.

The CLI (``dhp.app.cli``) is a thin layer over these.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

import tasks
from dhp import io
from dhp.app import figures, tables
from dhp.app.record import SWEEP_CRITERION, record_run
from dhp.evaluate import compare as compare_lib
from dhp.evaluate import sweep as sweep_lib
from dhp.evaluate.adapt import AdaptConfig, adapt_drives, keep_best
from dhp.evaluate.metrics import road_metrics
from dhp.evaluate.on_surrogate import drives_every_road, evaluate_on_surrogate
from dhp.evaluate.rollout import Camera
from dhp.evaluate.validate import DEFAULT_TAGS, RoadResult, drive_mujoco, mujoco_env, roads, summarise, validate
from dhp.learn.fuzzy import TSKController, blend
from dhp.learn.train import TrainingDiverged
from dhp.learn.tune import (
    TuneConfig,
    TuneResult,
    design_params,
    training_roads,
    tune,
)
from dhp.surrogate.bicycle import BicycleParams
from tasks import vehicles
from tasks.generator import selection_roads
from tasks.interface import CONTROL_TIMESTEP
from tasks.vehicles import PAPER, Vehicle

Progress = Callable[[float], None]


def params_hash(params: BicycleParams) -> str:
    text = json.dumps(params.to_dict(), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_surrogate(path: Path | None, label: str | None = None) -> tuple[BicycleParams, dict]:
    """Parameters from ``surrogate.json`` (as ``identify`` writes it), or the nominal ones;
    the provenance names ``label`` (default: the path) as the source."""
    if path is None:
        return BicycleParams(), {"source": "nominal (dhp.surrogate.bicycle defaults)"}
    d = io.read_json(path)
    if "params" not in d:
        raise ValueError(f"{path}: not a surrogate file (no 'params' key)")
    try:
        params = BicycleParams.from_dict(d["params"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: bad surrogate parameters ({e})") from None
    provenance = {"source": label or str(path)}
    car = io.mapping(d.get("provenance", {}), f"{path}: provenance").get("vehicle")
    if car is not None:  # the MuJoCo car it was identified on (files before vehicles: the paper's)
        provenance["vehicle"] = Vehicle.from_dict(car, f"{path}: provenance.vehicle").to_dict()
    return params, provenance


# The selection's goal per cost, reported beside the cost and ranking tunings of equal cost: U2's
# is the envelope goal, which holds the lateral acceleration to U2's own steady level; U1 does not
# price lateral acceleration at all (the paper's contrast: U1 holds more), so its goal is the lane
# half alone. (Ranked by the whole goal, the U1 tuning that missed it least was one whose cars
# crawled: J 475 on the selection roads against 1.0.) Tunings are ranked by the cost first: on the
# 80 selection roads it orders tunings as the evaluation set does in MuJoCo, where the roads off the
# goal, first until 2026-12-18, kept the worst of three (docs/TUNING.md, "Choosing between tunings").
SELECTION_GOAL = {"U1": "meets_lateral_goal", "U2": "meets_envelope_goal"}


def selection_score(controller: TSKController, params: BicycleParams, config: TuneConfig, specs) -> dict:
    """How a tuning drives the selection roads ``specs`` (``tasks.generator.selection_roads``) on the
    surrogate (no learning): the total cost under the tuning's own cost (what ranks tunings) and
    the roads missing the cost's selection goal (``SELECTION_GOAL``, which ranks equal costs)."""
    evaluation = evaluate_on_surrogate(controller, params, config.previews, config.cost, curves=specs)
    metrics = [m for m, _ in evaluation.values()]
    goal = SELECTION_GOAL[config.cost]
    return {"roads": len(specs), "goal": goal, "roads_missing_goal": int(sum(not m[goal] for m in metrics)),
            "cost": float(sum(m["cost"] for m in metrics))}


def selection_rank(selection: dict) -> tuple:
    """The order of :func:`selection_score`'s scores, greater better: the least cost, then the
    fewest roads off the goal."""
    return -selection["cost"], -selection["roads_missing_goal"]


def kpsi_table(controller: TSKController) -> list[dict]:
    """Learned heading gain per rule, as rows ``{rho_hat, v, Kpsi}`` (the paper's Fig 5)."""
    kpsi = controller.gains[:, 2]
    a = controller.antecedents
    return [{"rho_hat": float(r), "v": float(v), "Kpsi": float(k)} for r, v, k in zip(a.rho_c, a.v_c, kpsi)]


def visitation_table(result: TuneResult) -> list[dict]:
    """Seconds of full firing per rule over training, as rows ``{rho_hat, v, steering_s, speed_s}``."""
    a = result.controller.antecedents
    return [{"rho_hat": float(r), "v": float(v), "steering_s": float(s), "speed_s": float(p)}
            for r, v, s, p in zip(a.rho_c, a.v_c, *result.visitation)]


def _attempt(params: BicycleParams, config: TuneConfig, seed: int, curves, selection_specs,
             progress: Progress | None = None) -> dict:
    """One tuning of :func:`tune_stage` (also a process pool's task): its ``record`` for
    ``training.attempts`` and, unless it diverged, its result, evaluation, score and whether it
    drives every training road (``good``)."""
    try:
        result = tune(params, dataclasses.replace(config, seed=seed), progress=progress)
    except TrainingDiverged as e:  # a failed tuning like one that leaves the road: the next seed is tried
        return {"record": {"seed": seed, "diverged": str(e), "drives_every_road": False}, "error": e}
    evaluation = evaluate_on_surrogate(result.controller, params, config.previews, config.cost, curves=curves)
    good, worst, crashed = drives_every_road(evaluation)
    record = {"seed": seed, "worst_max_abs_ye": worst, "crashed": crashed, "drives_every_road": good,
              "wall_time_s": result.wall_time}
    score = (good, -worst)
    if good and selection_specs is not None:
        selection = selection_score(result.controller, params, config, selection_specs)
        record["selection"] = selection
        score = (good, *selection_rank(selection))
    return {"record": record, "result": result, "evaluation": evaluation, "score": score, "good": good}


def ignore_interrupts() -> None:
    """A pool worker's start: Ctrl-C is the parent's to handle (it ends the pool), not each worker's
    to print a traceback for."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _seeds(config: TuneConfig) -> list[int]:
    return [config.seed + a for a in range(config.attempts + config.n_candidates - 1)]


def _prepared(params: BicycleParams, config: TuneConfig):
    """What every tuning of a stage shares: the surrogate tuned on (with a design dead time, the
    one recorded), the training roads (the paper's curves or road files) and the selection roads
    (generated once for every tuning)."""
    return (design_params(params, config), training_roads(config),
            selection_roads() if config.n_candidates > 1 else None)


class QueuedStage(NamedTuple):
    """A tune stage's tunings queued on a :class:`TuningPool`: what :func:`tune_stage` takes as ``queued``."""

    pool: TuningPool
    config: TuneConfig
    prepared: tuple  # _prepared's: the surrogate tuned on, the training roads, the selection roads
    keys: list


class TuningPool:
    """Spawned processes that train the candidates of one tune stage or of several (the main job's
    U2 and U1): each stage's seeds are queued in order (:meth:`queue`), at most ``workers``
    tunings run at a time in the order queued, so one stage's tunings start as soon as the stages
    queued before it have none left to start, and a stage takes its own results in seed order
    (:meth:`result`); the seeds a stage stops before are dropped unstarted (:meth:`drop`). Each
    tuning is its own process's work, so a stage tries the same seeds and keeps the same tuning as
    one after another. A context manager: leaving it ends the processes (a tuning still running
    is dropped)."""

    POLL = 0.05  # s between looks at the running tunings while a stage waits for one

    def __init__(self, workers: int):
        import multiprocessing

        self.workers = workers
        self._pool = multiprocessing.get_context("spawn").Pool(workers, initializer=ignore_interrupts)
        self._waiting: list = []  # (key, arguments of _attempt), in the order queued
        self._started: dict = {}  # key -> its AsyncResult
        self._stages = 0

    def __enter__(self) -> TuningPool:
        return self

    def __exit__(self, *exc) -> None:
        self._pool.terminate()
        self._pool.join()

    def queue(self, params: BicycleParams, config: TuneConfig) -> QueuedStage:
        """Queues a stage's tunings (``tune_stage(params, ..., config, queued=...)`` takes them)."""
        prepared = _prepared(params, config)
        stage, self._stages = self._stages, self._stages + 1
        keys = [(stage, seed) for seed in _seeds(config)]
        self._waiting += [(key, (prepared[0], config, key[1], *prepared[1:])) for key in keys]
        self._start()
        return QueuedStage(self, config, prepared, keys)

    def _start(self) -> None:
        running = sum(not task.ready() for task in self._started.values())
        while self._waiting and running < self.workers:
            key, args = self._waiting.pop(0)
            self._started[key] = self._pool.apply_async(_attempt, args)
            running += 1

    def result(self, key) -> dict:
        """The tuning queued as ``key`` (:func:`_attempt`'s dict), once it is back."""
        while True:
            self._start()
            task = self._started.get(key)
            if task is not None and task.ready():
                return self._started.pop(key).get()
            (task or next(t for t in self._started.values() if not t.ready())).wait(self.POLL)

    @property
    def started(self) -> list:
        """The keys of the tunings started whose results no stage has taken yet."""
        return list(self._started)

    def drop(self, keys) -> None:
        """Forgets these tunings: those not started never are; a running one's result is discarded."""
        keys = set(keys)
        self._waiting = [(k, a) for k, a in self._waiting if k not in keys]
        for key in keys & self._started.keys():
            del self._started[key]


def _attempts(params, config: TuneConfig, curves, selection_specs, progress, workers: int, queued=None):
    """The stage's tunings in seed order, as :func:`_attempt` gives them, for as long as the
    caller takes them: from ``queued`` (a :class:`TuningPool`'s, for this stage), or with
    ``workers`` > 1 and several candidates wanted from a pool of their own, else one after another.
    The caller's stop rule, applied in seed order as the results come back, keeps what the
    sequential stage keeps; what it stops before is dropped."""
    seeds = _seeds(config)
    if queued is None and (workers <= 1 or config.n_candidates <= 1 or len(seeds) == 1):
        for seed in seeds:
            yield _attempt(params, config, seed, curves, selection_specs, progress)
        return
    if queued is None:
        with TuningPool(min(workers, len(seeds))) as pool:
            yield from _attempts(params, config, curves, selection_specs, progress, workers,
                                 queued=pool.queue(params, config))
        return
    pool, keys = queued.pool, queued.keys
    try:
        for i, key in enumerate(keys):
            out = pool.result(key)
            if progress is not None:
                progress((i + 1) / len(keys))
            yield out
    finally:
        pool.drop(keys)


def tune_stage(params: BicycleParams, provenance: dict, out: Path, config: TuneConfig,
               progress: Progress | None = None, workers: int = 1,
               queued=None) -> tuple[TSKController, TuneResult, dict]:
    """Train, evaluate on the surrogate, and write ``controller.json`` (atomically).

    DHP's tuning can drift off after converging, depending on its seed (an SUV's surrogate,
    seed 0: clean by the fourth pass, crashing on every curve by the last), and tunings that
    converge differ from seed to seed where the roads are sharp and fast. Tunings run with
    seeds ``seed, seed + 1, ...``; one that drives every training road on the surrogate without
    a crash and within 0.5 m is a candidate. With ``config.n_candidates`` = 1 the first candidate
    is kept; with more, the tunings go on until that many are found (at most ``attempts +
    candidates - 1`` in all) and the one that drives the selection roads
    (``tasks.generator.selection_roads``, training-side seeds) best on the surrogate is kept:
    the least cost, then the fewest roads missing the selection goal. With no candidate the best
    tried is kept. A tuning that diverges (``TrainingDiverged``) counts as one that failed; if
    every one diverges the last error is raised and nothing is written. Every tuning is reported
    in ``training.attempts``. ``workers`` > 1 trains the candidates that many at a time
    (:func:`_attempts`; the same seeds tried, the same one kept); ``queued``: this stage's
    tunings already queued on a :class:`TuningPool` shared with other stages (``config`` the same).
    With a design dead time the surrogate tuned on, and recorded, is the delayed one."""
    if queued is not None and queued.config != config:
        raise ValueError(f"the tunings queued are for another configuration ({queued.config}), not {config}")
    params, curves, selection_specs = queued.prepared if queued is not None else _prepared(params, config)
    attempts, best, good, diverged = [], None, [], None
    tunings = _attempts(params, config, curves, selection_specs, progress, workers, queued)
    for attempt, tuning in enumerate(tunings):
        attempts.append(tuning["record"])
        if "error" in tuning:
            diverged = tuning["error"]
        else:
            if best is None or tuning["score"] > best[0]:
                best = (tuning["score"], tuning["result"], tuning["evaluation"], tuning["record"]["seed"])
            if tuning["good"]:
                good.append(tuning)
        if len(good) == config.n_candidates or (not good and attempt + 1 == config.attempts):
            break
    tunings.close()
    if best is None:  # every tuning diverged: nothing is written
        raise diverged
    _, result, evaluation, seed = best
    averaged = None
    if config.keep == "mean" and len(good) > 1:
        mean = mean_of_tunings([t["result"] for t in good])
        mean_evaluation = evaluate_on_surrogate(mean.controller, params, config.previews, config.cost, curves=curves)
        if drives_every_road(mean_evaluation)[0]:  # else the best candidate is kept
            result, evaluation = mean, mean_evaluation
            averaged = [t["record"]["seed"] for t in good]
    n_cars = result.y_e.shape[1]  # the cars trained (the mixed curriculum's: the ten curves and the generated roads')
    late = result.late_episodes()
    summary = {
        "sim_seconds_to_converge": result.sim_seconds_to_converge(n_cars),
        "sim_seconds_trained": float(result.sim_seconds_per_car * n_cars),
        "wall_time_s": result.wall_time,
        "crashes": int(sum(e.crashed for e in result.episodes)),
        "crashes_last_half": int(sum(e.crashed for e in late)),
        "max_abs_ye_last_half": float(max((e.max_abs_ye for e in late), default=0.0)),
        "surrogate_evaluation": {name: m for name, (m, _) in evaluation.items()},
        "kpsi": kpsi_table(result.controller),
        "rule_visitation": visitation_table(result),
        "attempts": attempts,
    }
    if averaged is not None:  # the kept controller is the candidates' mean (TuneConfig.keep)
        summary["mean_of_seeds"] = averaged
    ctrl = result.controller
    ctrl.metadata.update({
        "trained_on": {"surrogate": {k: v for k, v in provenance.items() if k != "vehicle"},
                       "params_hash": params_hash(params), "params": params.to_dict(),
                       "vehicle": provenance.get("vehicle", PAPER.to_dict())},
        "config": config.to_dict(),
        "seed": seed,
        "training": summary,
        "critic": result.critic.to_dict(),
    })
    ctrl.save(out / "controller.json")
    return ctrl, result, evaluation


def mean_of_tunings(results: list[TuneResult]) -> TuneResult:
    """The first tuning's result with the controller's gains and the critic's weights the mean of
    every tuning's (``TuneConfig.keep = "mean"``); its training record (episodes, traces) stays the
    first's. The tunings share one structure (antecedents, speed law, critic scales): a mean of
    consequents is a mean of their control laws."""
    first = results[0]
    critic = copy.deepcopy(first.critic)
    critic.weights[:] = np.mean([r.critic.weights for r in results], axis=0)
    return dataclasses.replace(first, controller=blend([r.controller for r in results]), critic=critic)


def training_name(cost: str, controller: TSKController) -> str:
    """A training figure's name for ``cost``: where the controller kept is its candidates' mean
    (``TuneConfig.keep = "mean"``), the training drawn is one candidate's, and the name says whose."""
    seeds = controller.metadata.get("training", {}).get("mean_of_seeds")
    if not seeds:
        return cost
    return (f"{cost}, seed {controller.metadata.get('seed')}'s training (the mean of "
            f"{', '.join(str(s) for s in seeds)} kept)")


def tuning_figures(results: dict[str, tuple[TSKController, TuneResult, dict]], out: Path) -> list[Path]:
    """The paper's training figures for the costs that were tuned (U1 and/or U2)."""
    names = {c: training_name(c, r[0]) for c, r in results.items()}
    paths = [
        figures.training_lateral_error({names[c]: r[1].y_e for c, r in results.items()}, CONTROL_TIMESTEP,
                                       out / "figures" / "training_lateral_error.png"),
        figures.kpsi_by_velocity({c: r[0].gains for c, r in results.items()}, out / "figures" / "kpsi_by_velocity.png"),
        figures.rule_visitation({names[c]: r[1].visitation for c, r in results.items()},
                                out / "figures" / "rule_visitation.png"),
    ]
    evaluation = next(iter(results.values()))[2]
    sharp, moderate = "s_curve_10", "s_curve_04"
    if not {sharp, moderate} <= evaluation.keys():  # trained on road files: their sharpest and gentlest
        ranked = sorted(evaluation, key=lambda name: evaluation[name][0]["max_sustained_lat_acc"])
        sharp, moderate = ranked[-1], ranked[0]
    traces = {curve: {c: r[2][curve][1] for c, r in results.items()} for curve in dict.fromkeys((sharp, moderate))}
    paths.append(figures.lateral_acceleration(traces, out / "figures" / "lateral_acceleration.png"))
    return paths


def validate_stage(controller: TSKController, out: Path, tyres: str = "magic_formula", quick: bool = False,
                   training_curves: dict | None = None, progress=None, name: str | None = None,
                   video: bool = True, internals: bool = False,
                   tags: tuple[str, ...] = DEFAULT_TAGS, specs: list | None = None, vehicle=None,
                   workers: int = 1) -> list[RoadResult]:
    """Validate on the roads of ``tags`` (or on ``specs``, road specs such as a road file's),
    then write ``metrics.json`` and record ``run.rrd`` together (both or neither);
    ``name`` is the recording's id (default: the folder's name). ``video``: frames of MuJoCo's
    chase camera in the recording; ``internals``: the rules' firing and the critic's outputs too;
    ``vehicle``: the MuJoCo car (default: the controller's own, see :func:`dhp.evaluate.validate.validate`);
    ``workers``: MuJoCo drives at once (the same results)."""
    critic = controller.critic() if hasattr(controller, "critic") else None  # a bad one stops the stage here
    start = time.perf_counter()
    results = validate(controller, specs or roads(quick, tags), tyres=tyres, progress=progress,
                       camera=Camera() if video else None, vehicle=vehicle, workers=workers)
    wall = time.perf_counter() - start
    metrics = {
        "validation": {r.name: r.metrics for r in results},
        "summary": summarise(results),
        "training": controller.metadata.get("training", {}),
        "controller": {k: v for k, v in controller.metadata.items() if k in ("kind", "factory")},
        "validation_wall_time_s": wall,
        "tyres": tyres,
        "vehicle": results[0].mujoco.vehicle.to_dict(),
    }
    with io.written_together(out / "metrics.json", out / "run.rrd") as (metrics_path, recording_path):
        io.write_json(metrics_path, metrics)
        record_run(recording_path, results, controller, critic, training_curves, recording_id=name or out.name,
                   internals=internals)
    return results


def adapt_stage(controller: TSKController, out: Path, specs: list, tyres: str = "magic_formula", vehicle=None,
                config: AdaptConfig | None = None, progress=None, drives: int = 1) -> dict:
    """Each road driven in MuJoCo by the frozen controller, then ``drives`` times by the same
    controller learning online, carried from drive to drive
    (:func:`dhp.evaluate.adapt.adapt_drives`); writes ``adapt.json`` (the frozen drive's and
    every adapting drive's metrics and events; ``adapting`` is the last drive's; ``kept``: the
    controller of the best clean drive if it beat the frozen one (``keep_best``), driven frozen
    once more) and
    ``adapt.rrd`` (the last adapting drive with the frozen one beside it, and what learning
    changed in the gains over it) together."""
    car = controller.vehicle if vehicle is None else vehicle
    config = config or AdaptConfig()
    rows, results = {}, []

    def env(spec):
        return mujoco_env(spec, "U2", tyres, car, controller.previews)

    for i, spec in enumerate(specs):
        frozen = drive_mujoco(controller, spec, "U2", tyres, car, controller.previews)
        runs = adapt_drives(lambda spec=spec: env(spec), controller, drives, config=config)
        res = runs[-1]
        m_frozen = road_metrics(frozen, CONTROL_TIMESTEP)
        m_runs = [road_metrics(r.trace, CONTROL_TIMESTEP) for r in runs]
        m_adapt = m_runs[-1]
        best, kept = keep_best(runs, [m["cost"] for m in m_runs], m_frozen["cost"])
        kept_metrics = m_frozen if kept is None else road_metrics(  # the kept controller, driven frozen once more
            drive_mujoco(kept, spec, "U2", tyres, car, controller.previews), CONTROL_TIMESTEP)
        rows[spec.name] = {"frozen": m_frozen, "adapting": m_adapt, "updates": res.updates, "events": res.events,
                           "learning_from": res.learning_from,
                           "cost_ratio": m_adapt["cost"] / max(m_frozen["cost"], 1e-12),
                           "max_abs_ye_change": m_adapt["max_abs_ye"] - m_frozen["max_abs_ye"],
                           "drives": [{"max_abs_ye": m["max_abs_ye"], "cost": m["cost"], "updates": r.updates,
                                       "events": r.events} for r, m in zip(runs, m_runs)],
                           "kept": {"drive": best, "metrics": kept_metrics}}
        t = res.trace.time[1:len(res.gains) + 1]
        w = controller.firing(res.trace.road[:len(res.gains)], res.trace.state[:len(res.gains), 1])
        # What learning changed: the gains acting at the car's rules, adapted minus the frozen controller's
        effective = np.einsum("tr,trc->tc", w, res.gains - controller.gains[None])
        results.append(RoadResult(spec.name, spec.track, res.trace, None, {"mujoco": m_adapt, "frozen": m_frozen,
                                  "passed": m_adapt["passed"], "learning_from": res.learning_from,
                                  "events": res.events}, beside={"frozen": frozen}, group="adapting",
                                  series={"dKy": (t, effective[:, 1]), "dKpsi": (t, effective[:, 2]),
                                          "dKv": (t, effective[:, 4]),
                                          **({} if res.grip is None else {"grip": (t, res.grip, GRIP_VIEW)})}))
        if progress is not None:
            progress((i + 1) / len(specs))
    doc = {"roads": rows, "config": config.to_dict(), "drives": drives, "tyres": tyres,
           "vehicle": vehicles.vehicle(car).to_dict(),
           "summary": {"roads": len(rows), "rolled_back": sum(any(e["kind"] == "rollback" for e in r["events"])
                                                               for r in rows.values()),
                       "diverged": sum(any(e["kind"] == "diverged" for e in r["events"]) for r in rows.values()),
                       "worst_cost_ratio": max(r["cost_ratio"] for r in rows.values()),
                       "worst_max_abs_ye_change": max(r["max_abs_ye_change"] for r in rows.values())}}
    with io.written_together(out / "adapt.json", out / "adapt.rrd") as (doc_path, recording_path):
        io.write_json(doc_path, doc)
        record_run(recording_path, results, controller, recording_id=f"{out.name}-adapt")
    return doc


def default_comparison(run_dir: Path) -> Path:
    return run_dir / "comparison.json"


def comparison_figure_path(out: Path) -> Path:
    """The comparison's figure, beside its document: ``<stem>_lateral_acceleration.png``."""
    return out.with_name(f"{out.stem}_lateral_acceleration.png")


def compare_stage(run_dir: Path, quick: bool = False, optimal: bool = True, progress=None, road_names=None,
                  knot_time: float | None = None, max_iter: int | None = None, out: Path | None = None,
                  tags: tuple[str, ...] = DEFAULT_TAGS, vehicle=None, workers: int = 1) -> dict:
    """Compare the run's controller with the baselines (:func:`dhp.evaluate.compare.compare`) and
    write ``out`` (default ``run_dir/comparison.json``), a recording beside it and, with J*,
    the figure of the three roads where DHP's sustained lateral acceleration is highest."""
    out = default_comparison(run_dir) if out is None else out
    ctrl = TSKController.load(run_dir / "controller.json")
    surrogate = run_dir / "surrogate.json"
    params, _ = load_surrogate(surrogate if surrogate.exists() else None)
    result = compare_lib.compare(ctrl, params, quick=quick, optimal=optimal, progress=progress,
                                 road_names=road_names, knot_time=knot_time, max_iter=max_iter, tags=tags,
                                 vehicle=vehicle, workers=workers)
    io.write_json(out, result.doc)
    record_run(out.with_suffix(".rrd"), result.flat_results(), ctrl)
    if result.optimal_traces:
        ranked = sorted(result.results["dhp"], key=lambda r: -r.metrics["mujoco"]["max_sustained_lat_acc"])[:3]
        figures.lateral_acceleration({r.name: {"DHP, MuJoCo": r.mujoco, "DHP, surrogate": r.surrogate,
                                               "J*, surrogate": result.optimal_traces[r.name]} for r in ranked},
                                     comparison_figure_path(out))
    return result.doc


def _adapting_label(config: dict) -> str:
    """The adapting mode as the sweep's figure names it: with what it may switch to."""
    bank = "a bank slowing for the grip" if config.get("grip_speed") else "a bank"
    extra = [what for what, key in ((bank, "bank"), ("a library", "library")) if config.get(key)]
    return "adapting" + (f" (with {' and '.join(extra)})" if extra else "")


WORSE_RECORDED = 3  # the cases adapting made worse than frozen that a sweep's recording shows, both drives


def sweep_stage(controller: TSKController, out: Path, cases: int, seed: int = 0, workers: int = 2,
                ray_address: str | None = None, progress=None,
                tags: tuple[str, ...] = DEFAULT_TAGS, specs: list | None = None,
                vehicle=None, adapt: bool | AdaptConfig = False, fixed: dict | None = None,
                reidentify: int = 0, references: bool = False, noise_draws: int = 0,
                observer: float | None = None) -> tuple[list[dict], dict]:
    """Run ``cases`` seeded cases on the roads of ``tags`` (or on ``specs``, e.g. road files') with
    ``vehicle`` (default: the controller's own car), write ``sweep.json`` and record the
    worst three again, with their traces, in ``sweep.rrd`` (adapting, also the cases adapting made more than
    0.1 m worse than frozen, up to ``WORSE_RECORDED``, both drives: :func:`side_by_side`); returns the per-case
    results and the summary.
    ``adapt``: every case is driven again with the controller learning online
    (``dhp.evaluate.adapt``; ``True`` or an ``AdaptConfig``), and ``sweep.json`` holds both modes
    side by side (``adapting``, with its configuration); with ``noise_draws`` (2 or more) the cases adapting
    ended more than 0.03 m worse are driven again both ways over that many sensor-noise draws and
    judged on the mean (:func:`dhp.evaluate.sweep.judge_over_draws`; ``adapting.noise_draws``).
    ``fixed``: instead of random cases, one case per road with this perturbation
    (:func:`dhp.evaluate.sweep.fixed_cases`). ``reidentify``: the first that many cases also
    re-identified (their car identified, a controller tuned on it, driven:
    :func:`dhp.evaluate.sweep.reidentify_case`), side by side in ``sweep.json``
    (``reidentified``). ``references``: every case is also driven by the scheduled LQR and by the
    LQR told the case's car (:data:`dhp.evaluate.sweep.DRIVERS`; ``references``). ``observer``: every
    drive of every mode sees its state through a state observer of this gain
    (:mod:`dhp.evaluate.observer`; ``sweep.json``'s ``observer``), or None: the sensors as they read."""
    if noise_draws and not adapt:
        raise ValueError(f"noise_draws={noise_draws} judges adapting against frozen over noise draws: it needs adapt")
    if noise_draws:  # refused before the sweep is driven, not after
        sweep_lib.check_noise_draws(noise_draws)
    case_list = (sweep_lib.fixed_cases(fixed, tags, specs) if fixed else sweep_lib.make_cases(cases, seed, tags, specs))
    common = {"workers": workers, "ray_address": ray_address, "progress": progress, "specs": specs,
              "vehicle": vehicle, "observer": observer}  # every run_cases of the sweep
    results = sweep_lib.run_cases(case_list, controller, **common)
    summary = sweep_lib.summarise(results)
    car = controller.vehicle if vehicle is None else vehicle
    doc = {"summary": summary, "seed": seed, "vehicle": car.to_dict(), "fixed": dict(fixed or {}),
           "observer": observer, "cases": results}
    if adapt:
        adapted = sweep_lib.run_cases(case_list, controller, adapt=adapt, **common)
        change = [a["metrics"]["max_abs_ye"] - f["metrics"]["max_abs_ye"] for a, f in zip(adapted, results)]
        config = sweep_lib.adapt_config(adapt)
        worse = [f["case"]["index"] for f, a in zip(results, adapted) if sweep_lib.made_worse(f, a)]
        # recorded at the end, both drives: at most three, the worst first (a case's index is its place in case_list)
        shown = sorted(worse, key=lambda i: -change[i])[:WORSE_RECORDED]
        doc["adapting"] = {"summary": {**sweep_lib.summarise(adapted), "worst_max_abs_ye_change": float(max(change)),
                                       "cases_worse_by_over_0.1_m": len(worse), "cases_worse": worse,
                                       **sweep_lib.adapt_events(adapted)},
                           "config": config.to_dict(), "cases": adapted}
        if noise_draws:
            judged = sweep_lib.judge_over_draws(results, adapted, controller, config, noise_draws, **common)
            doc["adapting"]["noise_draws"] = judged
            doc["adapting"]["summary"]["over_noise_draws"] = {
                "draws": noise_draws, "over": judged["over"], "judged": len(judged["cases"]),
                "cases_worse_on_the_mean": judged["worse"]}
        summary["adapting"] = doc["adapting"]["summary"]
    if references:  # the same cases driven by the LQR and by the LQR told each car, side by side
        doc["references"] = {}
        for driver in ("lqr", "lqr_told", "lqr_told_static"):
            driven = sweep_lib.run_cases(case_list, controller, driver=driver, **common)
            doc["references"][driver] = {"summary": sweep_lib.summarise(driven), "about": sweep_lib.DRIVERS[driver],
                                         "cases": driven}
        summary["references"] = {name: ref["summary"] for name, ref in doc["references"].items()}
    if reidentify:
        subset = case_list[:reidentify]
        again = sweep_lib.reidentify_cases(subset, controller, workers=workers, progress=progress, specs=specs,
                                           vehicle=vehicle, observer=observer)
        done = [r for r in again if "failed" not in r]
        frozen = {r["case"]["index"]: r["metrics"] for r in results}
        moved = [r["metrics"]["max_abs_ye"] - frozen[r["case"]["index"]]["max_abs_ye"] for r in done]
        frozen_passed = int(sum(frozen[c.index]["passed"] for c in subset))
        doc["reidentified"] = {"summary": {**(sweep_lib.summarise(done) if done else {"cases": 0}),
                                           "failed": len(again) - len(done), "frozen_passed_on_these": frozen_passed,
                                           "worst_max_abs_ye_change": float(max(moved)) if moved else None},
                               "cases": again}
        summary["reidentified"] = doc["reidentified"]["summary"]
    io.write_json(out / "sweep.json", doc)
    label = _adapting_label(doc["adapting"]["config"]) if adapt else "adapting"
    figures.sweep_by_delay(tables.sweep_modes(summary, label), out / "figures" / "sweep_by_delay.png", observer)
    by_name = {s.name: s for s in specs or ()}
    spec_of = lambda name: by_name.get(name) or tasks.road(name)  # noqa: E731
    worst = [sweep_lib.run_case(case_list[i], controller.to_dict(), record=True, spec=spec_of(case_list[i].road),
                                vehicle=vehicle, observer=observer) for i in summary["worst_cases"]]
    recorded = [RoadResult(f"case_{w['case']['index']:03d}_{w['case']['road']}", spec_of(w["case"]["road"]).track,
                           w["trace"], None, {"mujoco": w["metrics"], "passed": w["metrics"]["passed"],
                                              "criteria": SWEEP_CRITERION, "observer": observer}, group="worst cases")
                for w in worst]
    if adapt:  # the cases adapting made worse than frozen, both drives
        draws = {row["index"]: row for row in doc["adapting"].get("noise_draws", {}).get("cases", ())}
        recorded += side_by_side([case_list[i] for i in shown], controller, adapt, spec_of, vehicle, draws, observer)
    record_run(out / "sweep.rrd", recorded, controller)
    return results, summary


GRIP_VIEW = "tyre grip estimated (of the surrogate's)"


def _grip_series(adapted: dict) -> dict:
    """An adapting drive's grip estimate over time for its recording (``AdaptConfig.grip_speed``), or none."""
    if "grip" not in adapted:
        return {}
    grip = adapted["grip"]
    return {"grip": (adapted["trace"].time[1:len(grip) + 1], grip, GRIP_VIEW)}


def side_by_side(cases: list, controller: TSKController, adapt, spec_of, vehicle=None,
                 draws: dict | None = None, observer: float | None = None) -> list[RoadResult]:
    """Each case driven again adapting (``adapt``: True or an ``AdaptConfig``) with its frozen drive beside
    it (orange), as the sweep's recording shows the cases adapting made worse; ``draws``: a case index's
    judgement over noise draws (``dhp.evaluate.sweep.judge_over_draws``' rows), shown in its summary;
    ``observer``: the sweep's (:func:`sweep_stage`)."""
    out = []
    for case in cases:
        spec = spec_of(case.road)
        drive = functools.partial(sweep_lib.run_case, case, controller.to_dict(), record=True, spec=spec,
                                  vehicle=vehicle, observer=observer)
        frozen, adapted = drive(), drive(adapt=adapt)
        m = adapted["metrics"]
        out.append(RoadResult(f"case_{case.index:03d}_{case.road}_adapting", spec.track, adapted["trace"], None,
                              {"mujoco": m, "frozen": frozen["metrics"], "passed": m["passed"],
                               "criteria": SWEEP_CRITERION, "observer": observer, **adapted["adapted"],
                               **({"over_noise_draws": draws[case.index]} if case.index in (draws or {}) else {})},
                              beside={"frozen": frozen["trace"]}, group="adapting worse than frozen",
                              series=_grip_series(adapted)))
    return out
