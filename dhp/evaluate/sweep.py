"""Robustness sweep: the tuned controller on perturbed MuJoCo cars and roads.

Each case (seeded, :func:`make_cases`) draws one road (training or held-out, the roads
of other tags, or roads from files) and a perturbed car (by default the car the
controller's surrogate was identified on; any ``tasks.vehicles`` car can be given):

* mass +/-20 % (chassis mass and inertia scaled), CG shifted fore/aft up to 0.2 m
  (the sensors stay at the geometric centre, where they are mounted);
* tyre friction 0.6-1.1 (Magic Formula peak per unit load, all four tyres);
* steering and drive delays up to 100 ms (the commands wait in a FIFO);
* Gaussian sensor noise on R (std per component up to 1x ``SENSOR_NOISE``);
* gusts: a lateral force pulse of up to 1.5 kN for 0.5 s every 4 s, alternating side.

Each case can be driven three ways: frozen (the tuned controller as it is), adapting (online
DHP while it drives, ``dhp.evaluate.adapt``) and re-identified (the case's car identified, a
controller tuned on that surrogate: :func:`reidentify_case`). Beside them, two references
(``DRIVERS``): the scheduled LQR designed on the same surrogate, and the same LQR told the
case's car, designed through its steering dead time with its speed law's lateral limit scaled
by its tyre friction (with all its feedback, or with the TSK steering rules' structure alone):
what a controller that knew the perturbation could do.

Cases run in parallel: on Ray when it is installed (a cluster when given an
address, else a local Ray), otherwise in a process pool. The same
:func:`run_case` runs either way. A case passes when the car does not crash and
stays within the paper's 1 m of the centreline.
"""

from __future__ import annotations

import collections
import copy
import functools
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace

import numpy as np

import tasks
from dhp.evaluate.adapt import AdaptConfig, adapt_drive
from dhp.evaluate.baselines import ScheduledLQR
from dhp.evaluate.metrics import passes_sweep, road_metrics
from dhp.evaluate.observer import Observer, check_gain
from dhp.evaluate.on_surrogate import drives_every_road, evaluate_on_surrogate
from dhp.evaluate.rollout import drive_many
from dhp.evaluate.validate import DEFAULT_TAGS
from dhp.evaluate.validate import roads as validation_roads
from dhp.learn.fuzzy import TSKController
from tasks import vehicles
from tasks.car import Physics
from tasks.cost import LAT_ACC_LIMIT
from tasks.interface import CONTROL_TIMESTEP

SENSOR_NOISE = np.array([0.005, 0.2, 0.005, 0.05, 0.005, 0.2, 0.3])  # std on R at noise 1
GUST_PERIOD, GUST_LENGTH = 4.0, 0.5  # s


@dataclass(frozen=True)
class Case:
    index: int
    road: str
    mass_scale: float
    cg_shift: float  # m, + forward
    friction: float  # peak mu
    steer_delay: float  # s
    drive_delay: float  # s
    sensor_noise: float  # x SENSOR_NOISE
    gust: float  # N, peak lateral force
    seed: int




def nominal_case(road: str = "s_curve_04") -> Case:
    return Case(0, road, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0)


def make_cases(n: int, seed: int = 0, tags: tuple[str, ...] = DEFAULT_TAGS, specs: list | None = None) -> list[Case]:
    """``n`` random cases from ``seed``, each on a registered road of ``tags`` (by default the
    validation roads) or on one of ``specs`` (road specs, e.g. from files); case 0 is always the
    nominal car, on the sharpest training curve (or on the first of ``specs``)."""
    if n < 1:
        raise ValueError(f"number of cases must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    names = [r.name for r in (specs or validation_roads(tags=tags))]
    cases = [replace(nominal_case(specs[0].name if specs else "s_curve_10"), seed=int(rng.integers(2 ** 31)))]
    for i in range(1, n):
        cases.append(Case(
            index=i, road=names[int(rng.integers(len(names)))],
            mass_scale=float(rng.uniform(0.8, 1.2)), cg_shift=float(rng.uniform(-0.2, 0.2)),
            friction=float(rng.uniform(0.6, 1.1)), steer_delay=float(rng.uniform(0.0, 0.1)),
            drive_delay=float(rng.uniform(0.0, 0.1)), sensor_noise=float(rng.uniform(0.0, 1.0)),
            gust=float(rng.uniform(0.0, 1500.0)), seed=int(rng.integers(2 ** 31)),
        ))
    return cases


# What a fixed perturbation (fixed_cases) may set, and the allowed values.
FIXED_RANGES = {"mass_scale": (0.5, 2.0), "cg_shift": (-0.5, 0.5), "friction": (0.3, 1.5), "steer_delay": (0.0, 0.5),
                "drive_delay": (0.0, 0.5), "sensor_noise": (0.0, 5.0), "gust": (0.0, 5000.0)}


def fixed_cases(perturbation: dict[str, float], tags: tuple[str, ...] = DEFAULT_TAGS,
                specs: list | None = None) -> list[Case]:
    """One case per road of ``tags`` (or of ``specs``), every one the nominal car with
    ``perturbation`` applied (e.g. ``{"mass_scale": 1.2, "friction": 0.8}``: a car 20 % heavier on
    tyres with 20 % less grip); unknown fields and values out of ``FIXED_RANGES`` are refused."""
    for key, value in perturbation.items():
        if key not in FIXED_RANGES:
            raise ValueError(f"unknown perturbation {key!r}; known: {', '.join(FIXED_RANGES)}")
        lo, hi = FIXED_RANGES[key]
        if not (isinstance(value, (int, float)) and lo <= value <= hi):
            raise ValueError(f"{key} must be in [{lo}, {hi}], got {value!r}")
    names = [r.name for r in (specs or validation_roads(tags=tags))]
    return [replace(nominal_case(name), index=i, **{k: float(v) for k, v in perturbation.items()})
            for i, name in enumerate(names)]


def _tyre(base, friction):
    return replace(base, lateral=replace(base.lateral, D=friction), longitudinal=replace(base.longitudinal, D=friction))


def adapt_config(adapt: bool | AdaptConfig) -> AdaptConfig | None:
    """The online learning a sweep's ``adapt`` asks for: None (frozen), an ``AdaptConfig`` as given,
    or for ``True`` the default one."""
    if isinstance(adapt, AdaptConfig):
        return adapt
    return AdaptConfig() if adapt else None


def run_case(case: Case, controller: dict, record: bool = False, spec=None, vehicle=None,
             adapt: bool | AdaptConfig = False, driver: str | Callable = "dhp", observer: float | None = None) -> dict:
    """Drive one case in MuJoCo on ``spec`` (default: the registered road ``case.road``) with the car
    ``vehicle`` perturbed (default: the one the controller's surrogate was identified on); returns
    its metrics (and the trace when ``record``). ``adapt``: the controller learns while it drives
    (``dhp.evaluate.adapt``; an ``AdaptConfig``, or ``True`` for the default one), through the same
    delays, noise and gusts. ``driver``: who drives it frozen (``DRIVERS``). ``observer``: the gain
    of a state observer between the sensors and the controller (``dhp.evaluate.observer``), either
    way, or None: the measurement as it is."""
    config = adapt_config(adapt)
    if config is None:
        return run_frozen([case], controller, record, [spec], vehicle, driver, observer)[0]
    ctrl = TSKController.from_dict(controller)
    env, applied, sensed = _case_env(case, ctrl, spec, vehicle)
    res = adapt_drive(env, ctrl, applied=applied, sensed=sensed, config=config, observer=observer)
    out = _result(case, res.trace, record)
    out["adapted"] = {"learning_from": res.learning_from, "updates": res.updates, "events": res.events}
    if record and res.grip is not None:  # the tyres' grip estimated after each step (AdaptConfig.grip_speed)
        out["grip"] = res.grip
    return out


def adapt_events(results: list[dict]) -> dict:
    """What the adapting drives did (``run_case``'s ``adapted``): the cases whose dead zone opened,
    and the cases with each kind of event (switched, frozen, rollback, diverged, ...)."""
    kinds: dict[str, int] = {}
    for r in results:
        for kind in {e["kind"] for e in r["adapted"]["events"]}:
            kinds[kind] = kinds.get(kind, 0) + 1
    return {"dead_zone_opened": sum(r["adapted"]["learning_from"] is not None for r in results),
            "cases_with_event": dict(sorted(kinds.items()))}


# Who drives a frozen case: the tuned controller, or a reference on the controller's surrogate.
DRIVERS = {
    "dhp": "the tuned controller",
    "lqr": "the scheduled LQR designed on the same surrogate",
    "lqr_told": "the LQR told the case's car: designed through its steering dead time, lateral limit x friction",
    "lqr_told_static": "the same told LQR with the TSK steering rules' structure: feedback on y_e and psi_e alone",
}


def case_drivers(driver, ctrl: TSKController, cases: list[Case]) -> list:
    """The controller that drives each case (one object shared where it is the same for all):
    ``driver`` is a name of ``DRIVERS`` or a picklable ``driver(ctrl, cases) -> list`` of them."""
    if callable(driver):
        return driver(ctrl, cases)
    if driver == "dhp":
        return [ctrl] * len(cases)
    if driver == "lqr":
        return [ScheduledLQR(ctrl.surrogate_params())] * len(cases)
    if driver in ("lqr_told", "lqr_told_static"):
        return [told_lqr(ctrl.surrogate_params(), case, static=driver == "lqr_told_static") for case in cases]
    raise ValueError(f"unknown driver {driver!r}; known: {', '.join(DRIVERS)}")


TOLD = ("delay", "grip")  # what a told reference may know of its case's car


def told_lqr(params, case: Case, static: bool = False, told: tuple[str, ...] = TOLD) -> ScheduledLQR:
    """The scheduled LQR for a car whose perturbation it is told: with ``"delay"``, designed
    through the case's steering dead time (in whole control periods, as the case's FIFO holds
    it); with ``"grip"``, holding the lateral acceleration its speed law allows to
    ``LAT_ACC_LIMIT`` times the tyre friction (at most the nominal limit). ``static``: the TSK
    steering rules' structure (``ScheduledLQR.static``). It sees the same noisy states and gusts
    as the tuned controller. The gains of each dead time are designed once per process
    (``_told_design``); each case gets its own copy (its own commands in flight)."""
    unknown = set(told) - set(TOLD)
    if unknown:
        raise ValueError(f"a told reference knows {', '.join(TOLD)}; got {', '.join(sorted(unknown))}")
    dead_time = int(round(case.steer_delay / CONTROL_TIMESTEP)) if "delay" in told else 0
    lqr = copy.deepcopy(_told_design(params, dead_time, static))
    if "grip" in told:  # the speed law's alone: the gains do not read it
        lqr.lat_acc_limit = LAT_ACC_LIMIT * min(1.0, case.friction)
        lqr.metadata["lat_acc_limit"] = lqr.lat_acc_limit
    return lqr


@functools.lru_cache(maxsize=64)
def _told_design(params, dead_time: int, static: bool) -> ScheduledLQR:
    return ScheduledLQR(params, dead_time=dead_time, static=static)


def run_frozen(cases: list[Case], controller: dict, record: bool = False, specs: list | None = None,
               vehicle=None, driver: str | Callable = "dhp", observer: float | None = None) -> list[dict]:
    """:func:`run_case` without learning for every case, the cars driven together (one batch,
    :func:`~dhp.evaluate.rollout.drive_many`: one controller call per control step for each
    driver, all of its cars at once); the same results as case by case. ``driver``: who drives
    (``DRIVERS``); ``observer``: see :func:`run_case` (one per car, on the controller's surrogate)."""
    ctrl = TSKController.from_dict(controller)
    drivers = case_drivers(driver, ctrl, cases)
    specs = [spec or tasks.road(case.road) for case, spec in zip(cases, specs or [None] * len(cases))]
    cars = [_case_env(case, ctrl, spec, vehicle, d.previews) for case, spec, d in zip(cases, specs, drivers)]
    observers = [None if observer is None else Observer(ctrl.surrogate_params(), spec.track, spec.speed, d.previews,
                                                        observer) for spec, d in zip(specs, drivers)]

    def act(observations, which):
        R = np.array([_sensed(cars[i], observers[i], obs) for i, obs in zip(which, observations)])
        road = np.array([obs["road"] for obs in observations])
        u = np.empty((len(which), 2))
        groups = collections.defaultdict(list)  # the cars of each driver object
        for row, i in enumerate(which):
            groups[id(drivers[i])].append(row)
        for rows in groups.values():
            u[rows] = drivers[which[rows[0]]].policy(R[rows], road[rows])
        for i, u_i in zip(which, u):
            if observers[i] is not None:
                observers[i].sent(u_i)
        return [cars[i][1](u_i) for i, u_i in zip(which, u)]
    traces = drive_many([env for env, _, _ in cars], act)
    return [_result(case, trace, record) for case, trace in zip(cases, traces)]


def _sensed(car: tuple, observer: Observer | None, observation) -> np.ndarray:
    """What a car's controller sees of its state: the sensors' reading of it (``car`` as
    :func:`_case_env` returns it), through ``observer`` where there is one."""
    env, _, sensed = car
    measured = sensed(observation["state"])
    if observer is None:
        return measured
    return observer.estimate(measured, observation["progress"][0], env.physics)


def _case_env(case: Case, ctrl: TSKController, spec, vehicle, previews: dict | None = None):
    """The case's task on its perturbed car: ``(env, applied, sensed)`` (:func:`perturbed_car`),
    with ``previews`` (default: the controller's)."""
    spec = spec or tasks.road(case.road)
    car = ctrl.vehicle if vehicle is None else vehicles.vehicle(vehicle)
    physics, applied, sensed = perturbed_car(case, car, spec.track)
    env = tasks.make_environment(spec.track, spec.speed, physics=physics, **(previews or ctrl.previews))
    return env, applied, sensed


def _result(case: Case, trace, record: bool) -> dict:
    m = road_metrics(trace, CONTROL_TIMESTEP)
    m["passed"] = passes_sweep(m)
    out = {"case": asdict(case), "metrics": m}
    if record:
        out["trace"] = trace
    return out


def perturbed_car(case: Case, car, track, seed: int | None = None):
    """Case ``case``'s car on ``track``: ``(physics, applied, sensed)``, its physics (mass, CG,
    tyre friction), ``applied(u)`` (the command through the delays' FIFOs; sets the gust of the
    moment) and ``sensed(R)`` (R with the sensor noise, drawn from ``seed``, default the case's)."""
    front, rear = car.tyres()
    physics = Physics.build(track, front_tyre=_tyre(front, case.friction), rear_tyre=_tyre(rear, case.friction),
                            mass_scale=case.mass_scale, cg_shift=case.cg_shift, vehicle=car)
    rng = np.random.default_rng(case.seed if seed is None else seed)
    delays = [int(round(d / CONTROL_TIMESTEP)) for d in (case.steer_delay, case.drive_delay)]
    queues = [collections.deque([0.0] * d) for d in delays]
    step = [0]

    def sensed(state):
        return state + rng.normal(size=7) * SENSOR_NOISE * case.sensor_noise

    def applied(u):
        out = np.empty(2)
        for j in range(2):
            queues[j].append(float(u[j]))
            out[j] = queues[j].popleft()
        t = step[0] * CONTROL_TIMESTEP
        step[0] += 1
        in_gust = (t % GUST_PERIOD) > GUST_PERIOD - GUST_LENGTH
        side = 1.0 if int(t // GUST_PERIOD) % 2 == 0 else -1.0
        psi = physics.heading()
        force = side * case.gust if in_gust else 0.0
        physics.disturbance = force * np.array([-np.sin(psi), np.cos(psi)])  # across the car
        return out

    return physics, applied, sensed


REIDENTIFY_SEEDS = 3  # tunings tried on a re-identified surrogate until one drives its training roads


def reidentify_case(case: Case, controller: dict, spec=None, vehicle=None, quick: bool = True,
                    observer: float | None = None) -> dict:
    """The third mode: identify the case's car (the identification manoeuvres driven on it, with its
    delays, noise and gusts; ``quick``: the reduced set), tune a controller on that surrogate with
    the given controller's configuration (one tuning; the next seed, up to ``REIDENTIFY_SEEDS``, if
    it diverges or does not drive its own training roads on that surrogate, as the tune stage
    would not keep it: the least bad kept),
    and drive the case with it. Returns :func:`run_case`'s result with the identified parameters,
    their held-out NRMSE, the identified steering path (servo lag and dead time, and the
    compliance, in the surrogate when the given controller's surrogate had them) and the
    tuning's seed (``identified``), or ``{"case", "identified", "failed"}`` when every tuning
    diverged. ``observer``: see :func:`run_case` (the drive's, on the re-identified surrogate)."""
    from dhp.learn.train import TrainingDiverged
    from dhp.learn.tune import TuneConfig, training_roads, tune
    from dhp.surrogate import identify as ident
    from dhp.surrogate.bicycle import nominal_params

    ctrl = TSKController.from_dict(controller)
    car = ctrl.vehicle if vehicle is None else vehicles.vehicle(vehicle)
    records, held = ident.drive_manoeuvres(
        case.seed % 1000, quick, vehicle=car, perturbed=lambda i, track: perturbed_car(case, car, track,
                                                                                        seed=case.seed + 1 + i))
    steering = ident.fit_steering(records)
    given = ctrl.surrogate_params().servo  # the re-identified surrogate takes the given one's steering model
    if given is not None and given.compliance is not None:
        steering["compliance"] = ident.fit_compliance(records, ident.servo_of(steering))
    servo = ident.servo_of(steering) if given is not None else None
    # the given surrogate's drive steer (measured on its car in a steady turn, not re-measured per case)
    initial = replace(nominal_params(car), drive_steer=ctrl.surrogate_params().drive_steer)
    fitted = ident.fit(records, held, initial=initial, nominal=ident.paper_nominal(car),
                       max_nfev=ident.QUICK_FIT_EVALUATIONS if quick else ident.FIT_EVALUATIONS, servo=servo)
    identified = {"params": fitted.params.to_dict(), "held_out_nrmse": fitted.held_out_nrmse, "steering": steering}
    keys = ("cost", "curriculum", "passes", "preview_time", "speed_preview_time")
    base = {k: v for k, v in ctrl.metadata.get("config", {}).items() if k in keys}
    base["speed_law"] = ctrl.speed_law  # the law it was tuned with ("paper" in a file from before the field)
    best = None  # (score, controller, config, seed)
    for seed in range(REIDENTIFY_SEEDS):
        config = TuneConfig(**base, seed=seed)
        try:
            tuned = tune(fitted.params, config).controller
        except TrainingDiverged:
            continue
        evaluation = evaluate_on_surrogate(tuned, fitted.params, config.previews, config.cost,
                                           curves=training_roads(config))
        good, worst, crashed = drives_every_road(evaluation)
        if best is None or (not crashed, -worst) > best[0]:
            best = ((not crashed, -worst), tuned, config, seed)
        if good:
            break
    if best is None:
        return {"case": asdict(case), "identified": identified,
                "failed": "every tuning on the re-identified surrogate diverged"}
    _, tuned, config, seed = best
    tuned.metadata["config"] = config.to_dict()
    tuned.metadata["trained_on"] = {"params": fitted.params.to_dict(), "vehicle": car.to_dict()}
    out = run_case(case, tuned.to_dict(), spec=spec, vehicle=car, observer=observer)
    out["identified"] = {**identified, "tuning_seed": seed}
    return out


FROZEN_BATCH = 10  # frozen cases driven together in one task of the pool


def run_cases(cases: list[Case], controller: TSKController, workers: int = 2, ray_address: str | None = None,
              progress=None, specs: list | None = None, vehicle=None, adapt: bool | AdaptConfig = False,
              driver: str | Callable = "dhp", observer: float | None = None) -> list[dict]:
    """All cases in parallel (Ray if installed, a case per task; else a process pool, the frozen
    cases ``FROZEN_BATCH`` at a time as one batch, :func:`run_frozen`), in case order; ``specs``:
    the roads the cases name when they are not registered ones; ``vehicle``: see :func:`run_case`;
    ``driver``: who drives the frozen cases (``DRIVERS``, or see :func:`case_drivers`; a reference
    never adapts); ``observer``: see :func:`run_case`."""
    if observer is not None:
        check_gain(observer)
    payload = controller.to_dict()
    spec_of = _specs_of(cases, specs)
    if not callable(driver) and driver not in DRIVERS:
        raise ValueError(f"unknown driver {driver!r}; known: {', '.join(DRIVERS)}")
    if driver != "dhp" and adapt_config(adapt) is not None:
        raise ValueError(f"driver {driver!r} is a reference controller: it does not adapt")
    try:
        import ray
    except ImportError:
        ray = None
    if ray is not None:
        ray.init(address=ray_address, ignore_reinit_error=True, log_to_driver=False)
        remote = ray.remote(run_case)
        futures = [remote.remote(c, payload, False, s, vehicle, adapt, driver, observer)
                   for c, s in zip(cases, spec_of)]
        results = []
        for i, f in enumerate(futures):
            results.append(ray.get(f))
            if progress is not None:
                progress((i + 1) / len(cases))
        return results
    if ray_address is not None:
        raise ValueError(f"a Ray address was given ({ray_address}) but ray is not installed; "
                         "pip install 'dhp-car[ray]'")
    n = len(cases)
    if adapt_config(adapt) is not None:  # every car learns on its own: a case per task
        return _on_pool(run_case, cases, ([payload] * n, [False] * n, spec_of, [vehicle] * n, [adapt] * n,
                                          ["dhp"] * n, [observer] * n), workers, progress)
    # frozen: the cases in batches of FROZEN_BATCH cars, a batch per task
    batches = [list(range(k, min(k + FROZEN_BATCH, n))) for k in range(0, n, FROZEN_BATCH)]
    k = len(batches)
    done = _on_pool(run_frozen, [[cases[i] for i in b] for b in batches],
                    ([payload] * k, [False] * k, [[spec_of[i] for i in b] for b in batches], [vehicle] * k,
                     [driver] * k, [observer] * k), workers, progress)
    return [result for batch in done for result in batch]


def reidentify_cases(cases: list[Case], controller: TSKController, workers: int = 2, progress=None,
                     specs: list | None = None, vehicle=None, observer: float | None = None) -> list[dict]:
    """:func:`reidentify_case` for every case, on a process pool, in case order."""
    n = len(cases)
    return _on_pool(reidentify_case, cases, ([controller.to_dict()] * n, _specs_of(cases, specs), [vehicle] * n,
                                             [True] * n, [observer] * n), workers, progress)


def _specs_of(cases: list[Case], specs: list | None) -> list:
    """Each case's road spec among ``specs`` (None for a registered road, which the case loads)."""
    by_name = {s.name: s for s in specs or ()}
    return [by_name.get(c.road) for c in cases]


def _on_pool(work, cases: list, columns: tuple, workers: int, progress) -> list:
    """``work(case, *column values)`` for every case (or batch of cases) on a process pool, in
    order, with progress."""
    results = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, r in enumerate(pool.map(work, cases, *columns)):
            results.append(r)
            if progress is not None:
                progress((i + 1) / len(cases))
    return results


WORSE_BY = 0.1  # m of max |y_e|: an adapting drive this much worse than the frozen one is a case made worse


def made_worse(frozen: dict, adapting: dict) -> bool:
    """Whether one case's adapting drive (its result, as ``run_cases`` returns it) is more than
    ``WORSE_BY`` worse than its frozen drive in max |y_e| (issue 18's "never worse than frozen")."""
    return adapting["metrics"]["max_abs_ye"] - frozen["metrics"]["max_abs_ye"] > WORSE_BY


NEARLY_WORSE = 0.03  # m of max |y_e|: cases adapting ended this much worse are judged again over noise draws


def case_of(result: dict) -> Case:
    """The case a result (as :func:`run_cases` returns it and ``sweep.json`` holds it) was driven for."""
    return Case(**{name: result["case"][name] for name in Case.__dataclass_fields__})


def noise_draws(case: Case, n: int) -> list[Case]:
    """``case`` with its sensor-noise seed + 0 .. ``n`` - 1 (the first is the case itself), the rest of
    the car as drawn."""
    return [replace(case, seed=case.seed + k) for k in range(n)]


def over_draws(frozen: list[float], adapting: list[float]) -> dict:
    """One case's max |y_e| over its noise draws, frozen and adapting: on how many draws adapting is
    more than ``WORSE_BY`` worse, and the means' difference (worse on the mean past ``WORSE_BY``)."""
    frozen, adapting = np.asarray(frozen, float), np.asarray(adapting, float)
    change = float(adapting.mean() - frozen.mean())
    return {"frozen": frozen.tolist(), "adapting": adapting.tolist(), "worse_by": WORSE_BY,
            "worse_draws": int(np.sum(adapting - frozen > WORSE_BY)), "mean_change": change,
            "worse_on_the_mean": change > WORSE_BY}


def check_noise_draws(draws) -> int:
    """``draws``, if it is a number of sensor-noise draws to judge a case over (2-100), else a ValueError."""
    if not (isinstance(draws, int) and 2 <= draws <= 100):
        raise ValueError(f"noise draws must be an integer in [2, 100], got {draws!r}")
    return draws


def judge_over_draws(frozen: list[dict], adapting: list[dict], controller: TSKController, adapt: AdaptConfig,
                     draws: int, over: float = NEARLY_WORSE, workers: int = 2, ray_address: str | None = None,
                     specs: list | None = None, vehicle=None, progress=None, observer: float | None = None) -> dict:
    """Issue 18's "never worse than frozen", judged on the mean of sensor-noise draws: every case whose
    adapting drive ended more than ``over`` worse than its frozen one (results as :func:`run_cases`
    returns them, in the same order) driven again frozen and adapting over ``draws`` noise seeds
    (:func:`noise_draws`). Returns ``{"draws", "over", "cases": [{"index", **over_draws(...)}], "worse":
    [the indices worse on the mean]}``. ``observer``: the sweep's (:func:`run_case`), both ways."""
    check_noise_draws(draws)
    picked = [case_of(f) for f, a in zip(frozen, adapting)
              if a["metrics"]["max_abs_ye"] - f["metrics"]["max_abs_ye"] > over]
    cases = [c for case in picked for c in noise_draws(case, draws)]
    again = []
    if cases:
        common = {"workers": workers, "ray_address": ray_address, "specs": specs, "vehicle": vehicle,
                  "progress": progress, "observer": observer}
        f = run_cases(cases, controller, **common)
        a = run_cases(cases, controller, adapt=adapt, **common)
        for i, case in enumerate(picked):
            rows = slice(i * draws, (i + 1) * draws)
            again.append({"index": case.index, **over_draws([r["metrics"]["max_abs_ye"] for r in f[rows]],
                                                            [r["metrics"]["max_abs_ye"] for r in a[rows]])})
    return {"draws": draws, "over": over, "cases": again,
            "worse": [v["index"] for v in again if v["worse_on_the_mean"]]}


DELAY_BINS = ((0.0, 0.025), (0.025, 0.05), (0.05, 0.075), (0.075, 0.1))  # s, steering delay


def by_steering_delay(results: list[dict]) -> list[dict]:
    """Cases and passes per steering-delay bin (0-25, 25-50, 50-75, 75-100 ms)."""
    rows = []
    for lo, hi in DELAY_BINS:
        inside = [r for r in results if lo <= r["case"]["steer_delay"] < hi or (hi == DELAY_BINS[-1][1]
                                                                                 and r["case"]["steer_delay"] == hi)]
        rows.append({"steer_delay_ms": [lo * 1e3, hi * 1e3], "cases": len(inside),
                     "passed": int(sum(r["metrics"]["passed"] for r in inside))})
    return rows


def summarise(results: list[dict]) -> dict:
    ms = [r["metrics"] for r in results]
    worst = sorted(range(len(results)), key=lambda i: -ms[i]["max_abs_ye"])
    return {
        "cases": len(results),
        "passed": int(sum(m["passed"] for m in ms)),
        "pass_rate": float(np.mean([m["passed"] for m in ms])),
        "crashes": int(sum(m["crashed"] for m in ms)),
        "worst_max_abs_ye": float(max(m["max_abs_ye"] for m in ms)),
        "worst_sustained_lat_acc": float(max(m["max_sustained_lat_acc"] for m in ms)),
        "worst_cases": [results[i]["case"]["index"] for i in worst[:3]],
        "by_steering_delay": by_steering_delay(results),
    }
