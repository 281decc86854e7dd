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

Cases run in parallel: on Ray when it is installed (a cluster when given an
address, else a local Ray), otherwise in a process pool. The same
:func:`run_case` runs either way. A case passes when the car does not crash and
stays within the paper's 1 m of the centreline.
"""

from __future__ import annotations

import collections
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace

import numpy as np

import tasks
from dhp.evaluate.adapt import adapt_drive
from dhp.evaluate.metrics import road_metrics
from dhp.evaluate.rollout import drive
from dhp.evaluate.validate import DEFAULT_TAGS
from dhp.evaluate.validate import roads as validation_roads
from dhp.learn.fuzzy import TSKController
from tasks import vehicles
from tasks.car import Physics
from tasks.criteria import LATERAL_ERROR_LIMIT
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


def run_case(case: Case, controller: dict, record: bool = False, spec=None, vehicle=None,
             adapt: bool = False) -> dict:
    """Drive one case in MuJoCo on ``spec`` (default: the registered road ``case.road``) with the car
    ``vehicle`` perturbed (default: the one the controller's surrogate was identified on); returns
    its metrics (and the trace when ``record``). ``adapt``: the controller learns while it drives
    (``dhp.evaluate.adapt``), through the same delays, noise and gusts."""
    ctrl = TSKController.from_dict(controller)
    spec = spec or tasks.road(case.road)
    car = ctrl.vehicle if vehicle is None else vehicles.vehicle(vehicle)
    front, rear = car.tyres()
    physics = Physics.build(spec.track, front_tyre=_tyre(front, case.friction), rear_tyre=_tyre(rear, case.friction),
                            mass_scale=case.mass_scale, cg_shift=case.cg_shift, vehicle=car)
    env = tasks.make_environment(spec.track, spec.speed, physics=physics, **ctrl.previews)
    rng = np.random.default_rng(case.seed)
    policy = ctrl.policy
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

    if adapt:
        trace = adapt_drive(env, ctrl, applied=applied, sensed=sensed).trace
    else:
        trace = drive(env, lambda obs: applied(policy(sensed(obs["state"])[None], obs["road"][None])[0]))
    m = road_metrics(trace, CONTROL_TIMESTEP)
    m["passed"] = bool(not m["crashed"] and m["status"] == "finished" and m["max_abs_ye"] <= LATERAL_ERROR_LIMIT)
    out = {"case": asdict(case), "metrics": m}
    if record:
        out["trace"] = trace
    return out


def run_cases(cases: list[Case], controller: TSKController, workers: int = 2, ray_address: str | None = None,
              progress=None, specs: list | None = None, vehicle=None, adapt: bool = False) -> list[dict]:
    """All cases in parallel (Ray if installed, else a process pool), in case order; ``specs``: the
    roads the cases name when they are not registered ones; ``vehicle``: see :func:`run_case`."""
    payload = controller.to_dict()
    by_name = {s.name: s for s in specs or ()}
    spec_of = [by_name.get(c.road) for c in cases]
    try:
        import ray
    except ImportError:
        ray = None
    if ray is not None:
        ray.init(address=ray_address, ignore_reinit_error=True, log_to_driver=False)
        remote = ray.remote(run_case)
        futures = [remote.remote(c, payload, False, s, vehicle, adapt) for c, s in zip(cases, spec_of)]
        results = []
        for i, f in enumerate(futures):
            results.append(ray.get(f))
            if progress is not None:
                progress((i + 1) / len(cases))
        return results
    if ray_address is not None:
        raise ValueError(f"a Ray address was given ({ray_address}) but ray is not installed; "
                         "pip install 'dhp-car[ray]'")
    results = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        n = len(cases)
        for i, r in enumerate(pool.map(run_case, cases, [payload] * n, [False] * n, spec_of, [vehicle] * n,
                                       [adapt] * n)):
            results.append(r)
            if progress is not None:
                progress((i + 1) / len(cases))
    return results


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
