"""Identify the surrogate's parameters from MuJoCo data, and prove the fit on unseen data.

1. Excitation manoeuvres in the MuJoCo task (a long straight road, crash
   termination off): steering steps and ramps to tyre saturation, sine sweeps,
   throttle and brake steps, coast-down, 15-45 m/s, both directions; amplitudes and
   frequencies drawn from a seeded generator. Recorded: R, the commanded actions,
   the lateral acceleration.
2. Fit (``scipy.optimize.least_squares``, bounded, trust-region reflective) of the
   axle Magic Formula coefficients (B, C, D front and rear; B, D drive), drag,
   rolling resistance and yaw inertia. Residual: *multiple shooting*: every record
   is cut into 1 s windows; each window is simulated open-loop from its measured
   initial state with the recorded actions and compared with MuJoCo in sideslip,
   speed, yaw rate and lateral acceleration (each divided by a typical magnitude).
   Mass and axle positions are the car's, known from its model (``tasks.vehicles``; the
   fit starts from :func:`~dhp.surrogate.bicycle.nominal_params` of that car, and the
   bounds of the forces and the inertia scale with its weight); the E shape
   factors stay at their nominal values (the data hardly constrain them).
3. Confidence intervals (95 %) from the residual Jacobian at the solution,
   ``cov = s^2 (J^T J)^-1``; a parameter is flagged *unidentified* when its interval's
   half-width exceeds half its value or it lies in a direction whose singular value
   is below 1e-6 of the largest.
4. Held-out manoeuvres (another seed, random multi-step inputs, never fitted):
   open-loop predictions over each whole 8 s record, NRMSE per signal
   (``RMSE / (max - min)`` of the MuJoCo signal), for the fit and for the nominal
   parameters.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

import tasks
from dhp.surrogate import kernels
from dhp.surrogate.bicycle import BicycleParams, nominal_params, step_world, world_derivatives
from dhp.surrogate.servo import MAX_DEAD_TIME, Servo
from tasks import vehicles
from tasks.car import CAR_XML
from tasks.driver import SpeedHold
from tasks.interface import CONTROL_TIMESTEP
from tasks.track import Track
from tasks.tyre import FRONT, REAR

SIGNALS = ("beta", "v", "rho", "lat_acc")
SIGNAL_SCALE = np.array([0.01, 0.3, 0.01, 0.2])  # residual weights: rad, m/s, rad/s, m/s^2
WINDOW = 1.0  # s, multiple-shooting horizon
FIT_EVALUATIONS = 60  # least squares' budget of residual evaluations (its finite-difference Jacobians not counted)
# --quick's budget: on the quick manoeuvres the held-out NRMSE after 20 evaluations is within 0.001 of
# the one after 60 on every signal (beta 0.026 vs 0.025, rho 0.023 vs 0.023), in a third of the time.
QUICK_FIT_EVALUATIONS = 20
MIN_RECORD = 2.0  # s: shorter records cannot hold a window and its start-up
# (name, lower, upper) of each fitted parameter; see ``_with``.
FITTED = (
    ("front.B", 3.0, 40.0), ("front.C", 1.0, 1.9), ("front.D", 1000.0, 6000.0),
    ("rear.B", 3.0, 40.0), ("rear.C", 1.0, 1.9), ("rear.D", 1000.0, 6000.0),
    ("drive.B", 3.0, 40.0), ("drive.C", 1.0, 1.9), ("drive.D", 1000.0, 6000.0), ("drive.E", -3.0, 0.9),
    ("drag", 0.05, 2.0), ("rolling", 0.0, 400.0), ("yaw_inertia", 300.0, 3000.0), ("cg_height", 0.0, 1.0),
)


@dataclass(frozen=True)
class Record:
    """One manoeuvre's data at the control period; ``u[t]`` is applied after row ``t``."""

    name: str
    R: np.ndarray  # (T, 7)
    u: np.ndarray  # (T, 2)
    lat_acc: np.ndarray  # (T,)
    steer: np.ndarray | None = None  # (T,) rad, MuJoCo's road wheels' mean steering angle after each period

    def check(self) -> Record:
        T = len(self.R)
        if T == 0:
            raise ValueError(f"record {self.name!r} is empty")
        if self.R.shape != (T, 7) or self.u.shape != (T, 2) or self.lat_acc.shape != (T,):
            raise ValueError(f"record {self.name!r}: inconsistent shapes R {self.R.shape}, u {self.u.shape}, "
                             f"lat_acc {self.lat_acc.shape}")
        if T * CONTROL_TIMESTEP < MIN_RECORD:
            raise ValueError(f"record {self.name!r} is {T * CONTROL_TIMESTEP:.2f} s long; need >= {MIN_RECORD} s")
        if self.steer is not None and self.steer.shape != (T,):
            raise ValueError(f"record {self.name!r}: steer has shape {self.steer.shape}, expected ({T},)")
        for field in ("R", "u", "lat_acc") + (("steer",) if self.steer is not None else ()):
            if not np.all(np.isfinite(getattr(self, field))):
                raise ValueError(f"record {self.name!r}: {field} has NaN or Inf")
        return self

    @property
    def measured(self) -> np.ndarray:
        """(T, 4) sideslip, speed, yaw rate, lateral acceleration."""
        return np.column_stack([self.R[:, 0], self.R[:, 1], self.R[:, 2], self.lat_acc])


@dataclass(frozen=True)
class Manoeuvre:
    name: str
    speed: float  # m/s at the start
    duration: float  # s
    inputs: Callable[[float, dict], np.ndarray]  # (t, observation) -> [delta_f, kappa]


# Softer than the plant check's default: the excitation's recorded actions include it, and the
# fit was calibrated on data driven with these values.
_EXCITATION_HOLD = SpeedHold(gain=0.03, bias=0.008)


def _hold(v_target: float):
    """Slip that holds ``v_target`` (the recorded actions include it)."""
    return lambda obs: _EXCITATION_HOLD(v_target, obs["state"][1])


def excitation_set(seed: int = 0, quick: bool = False) -> list[Manoeuvre]:
    """The fitting manoeuvres (see module docstring); ``quick`` keeps a reduced set."""
    rng = np.random.default_rng(seed)
    out: list[Manoeuvre] = []
    speeds = (20.0, 35.0) if quick else (15.0, 25.0, 35.0, 45.0)
    for v in speeds:
        hold = _hold(v)
        for sign in (+1, -1):
            amp = sign * rng.uniform(0.6, 1.0) * min(0.06, 2.5 * 6.0 / v ** 2)  # up to ~6 m/s^2 asked
            out.append(Manoeuvre(f"step_{v:.0f}_{sign:+d}", v, 5.0,
                                 lambda t, o, a=amp, h=hold: np.array([a if t > 0.5 else 0.0, h(o)])))
        top = rng.uniform(0.9, 1.2) * 2.5 * 12.0 / v ** 2  # ramps well past saturation
        out.append(Manoeuvre(f"ramp_{v:.0f}", v, 6.0,
                             lambda t, o, a=top, h=hold: np.array([a * min(t / 5.0, 1.0), h(o)])))
        f1 = rng.uniform(1.5, 2.5)
        amp = 0.5 * 2.5 * 4.0 / v ** 2
        out.append(Manoeuvre(f"sweep_{v:.0f}", v, 8.0, lambda t, o, a=amp, f=f1, h=hold: np.array(
            [a * np.sin(2 * np.pi * (0.1 + (f - 0.1) * t / 16.0) * t), h(o)])))
    for v in ((25.0,) if quick else (20.0, 30.0, 40.0)):
        for kappa in (0.05, -0.05, -0.15):
            k = kappa * rng.uniform(0.8, 1.2)
            out.append(Manoeuvre(f"slip_{v:.0f}_{kappa:+.2f}", v, 3.0,
                                 lambda t, o, k=k: np.array([0.0, k if t > 0.3 else 0.008])))
    out.append(Manoeuvre("coast_45", 45.0, 6.0 if quick else 12.0, lambda t, o: np.array([0.0, 0.0])))
    return out


def validation_set(seed: int = 1000, count: int = 6) -> list[Manoeuvre]:
    """Held-out manoeuvres: random multi-step steering and slip sequences, 8 s each."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        v = rng.uniform(18.0, 42.0)
        times = np.sort(rng.uniform(0.5, 7.5, 6))
        deltas = rng.uniform(-1, 1, 6) * 2.5 * 5.0 / v ** 2
        kappas = rng.uniform(-0.06, 0.05, 6)

        def inputs(t, o, times=times, deltas=deltas, kappas=kappas):
            j = np.searchsorted(times, t) - 1
            return np.array([0.0, 0.008]) if j < 0 else np.array([deltas[j], kappas[j]])

        out.append(Manoeuvre(f"held_out_{i}", float(v), 8.0, inputs))
    return out


def run_manoeuvre(m: Manoeuvre, tyres: str = "magic_formula", vehicle="paper", perturbed=None) -> Record:
    """Drive ``m`` in the MuJoCo task on a straight road (no crash termination). A perturbed car
    (``dhp.evaluate.sweep``'s re-identification): ``perturbed(track)`` gives ``(physics, applied,
    sensed)``, its physics, what reaches the car for a command ``u`` (``applied(u)``: delays) and
    what its sensors report for a state (``sensed(R)``: noise); the record keeps the command and
    the sensed state."""
    track = Track.from_segments([(max(60.0 * m.duration, 100.0), 0.0)])
    physics, applied, sensed = perturbed(track) if perturbed is not None else (None, None, None)
    env = tasks.load("drive", track=track, speed=float(np.clip(m.speed, 5.0, 45.0)), tyres=tyres, vehicle=vehicle,
                     crash_lateral_error=None, environment_kwargs={"time_limit": m.duration + 1.0}, physics=physics)
    ts = env.reset()
    R, U, A, S = [], [], [], []
    steps = int(round(m.duration / CONTROL_TIMESTEP))
    for k in range(steps):
        state = ts.observation["state"] if sensed is None else sensed(ts.observation["state"])
        u = np.asarray(m.inputs(k * CONTROL_TIMESTEP, {**ts.observation, "state": state}), dtype=float)
        R.append(state)
        A.append(ts.observation["lateral_acceleration"][0])
        U.append(u)
        ts = env.step(u if applied is None else applied(u))
        S.append(float(np.mean(env.physics.steering_angles())))
        if ts.last():
            break
    return Record(m.name, np.array(R), np.array(U), np.array(A), np.array(S)).check()


# -- the fit ---------------------------------------------------------------------------


def _get(p: BicycleParams, name: str) -> float:
    obj, _, attr = name.rpartition(".")
    return float(getattr(getattr(p, obj), attr) if obj else getattr(p, attr))


def _with(p: BicycleParams, theta: np.ndarray) -> BicycleParams:
    changes: dict = {}
    for (name, _, _), value in zip(FITTED, theta):
        obj, _, attr = name.rpartition(".")
        if obj:
            changes[obj] = replace(changes.get(obj, getattr(p, obj)), **{attr: float(value)})
        else:
            changes[attr] = float(value)
    return replace(p, **changes)


def simulate(p: BicycleParams, X0: np.ndarray, U: np.ndarray, backend: str = "compiled") -> np.ndarray:
    """Open-loop predictions (W, H, 4) of sideslip, speed, yaw rate, lateral acceleration
    for W starts ``X0`` (W, 3: beta, v, rho) under actions ``U`` (W, H, 2) whose steering is
    the wheel angle (the single-track body alone; :func:`with_servo` turns commands into
    angles); ``backend``:
    the whole drive in one compiled call (``dhp.surrogate.kernels.simulate``) or step by step
    on the numpy reference."""
    if backend == "compiled":  # any other name: the reference's functions check it
        X0, U = (np.ascontiguousarray(a, dtype=float) for a in (X0, U))
        return kernels.simulate(kernels.pack(p), X0, U, CONTROL_TIMESTEP)
    W, H, _ = U.shape
    X = np.zeros((W, 6))
    X[:, :3] = X0
    out = np.empty((W, H, 4))
    for k in range(H):
        xdot, _ = world_derivatives(p, X, U[:, k], backend=backend)
        out[:, k] = np.column_stack([X[:, 0], X[:, 1], X[:, 2], X[:, 1] * (xdot[:, 0] + X[:, 2])])
        X = step_world(p, X, U[:, k], backend=backend)
    return out


def _windows(records: list[Record], steps: int):
    X0, U, Y = [], [], []
    for r in records:
        for start in range(0, len(r.R) - steps + 1, steps):
            sl = slice(start, start + steps)
            X0.append(r.R[start, :3])
            U.append(r.u[sl])
            Y.append(r.measured[sl])
    if not X0:
        raise ValueError("no record is long enough for one fitting window")
    return np.array(X0), np.array(U), np.array(Y)


def nrmse(predicted: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Per signal (last axis): RMSE over everything else / range of the measured signal."""
    axes = tuple(range(measured.ndim - 1))
    err = np.sqrt(np.mean((predicted - measured) ** 2, axis=axes))
    span = np.ptp(measured.reshape(-1, measured.shape[-1]), axis=0)
    return err / np.maximum(span, 1e-9)


def held_out_nrmse(p: BicycleParams, records: list[Record]) -> dict:
    """Open-loop prediction of each whole record from its first state (through ``p``'s servo,
    if it has one)."""
    pred = [simulate(p, r.R[:1, :3], r.u[None])[0] for r in body_inputs(records, p.servo)]
    meas = np.concatenate([r.measured for r in records])
    scores = nrmse(np.concatenate(pred), meas)
    return {name: float(s) for name, s in zip(SIGNALS, scores)}


@dataclass
class FitResult:
    params: BicycleParams
    estimates: dict  # name -> {value, ci95, nominal, identified}
    fit_nrmse: dict
    held_out_nrmse: dict
    held_out_nrmse_nominal: dict  # the paper's nominal model (paper_nominal) on the same data
    cost: float
    nfev: int
    wall_time: float


def bounds(initial: BicycleParams) -> tuple[np.ndarray, np.ndarray]:
    """``FITTED``'s bounds for a car like ``initial``: forces scale with its weight, the yaw
    inertia with ``m l_f l_b`` (the paper's car: ``FITTED`` as written)."""
    ref = BicycleParams()
    weight = initial.mass / ref.mass
    inertia = initial.mass * initial.l_f * initial.l_b / (ref.mass * ref.l_f * ref.l_b)
    factor = np.array([weight if name.endswith(".D") or name == "rolling" else
                       inertia if name == "yaw_inertia" else 1.0 for name, _, _ in FITTED])
    lo = np.array([b[1] for b in FITTED]) * factor
    hi = np.array([b[2] for b in FITTED]) * factor
    return lo, hi


def fit(records: list[Record], held_out: list[Record], initial: BicycleParams | None = None,
        nominal: BicycleParams | None = None, max_nfev: int = FIT_EVALUATIONS, servo: Servo | None = None) -> FitResult:
    """Fit ``FITTED`` parameters by multiple shooting from ``initial`` (default: the paper's
    car); score on ``held_out``, beside ``nominal`` (default: :func:`paper_nominal`). With a
    ``servo`` (:func:`fit_steering`'s) the body is fitted on the angles it puts on the wheels
    and the parameters carry it; without, the command is the angle (the paper's model)."""
    if not records:
        raise ValueError("no fitting records")
    if not held_out:
        raise ValueError("no held-out records")
    for r in (*records, *held_out):
        r.check()
    start = time.perf_counter()
    initial = replace(initial or BicycleParams(), servo=None)
    steps = int(round(WINDOW / CONTROL_TIMESTEP))
    X0, U, Y = _windows(body_inputs(records, servo), steps)
    lo, hi = bounds(initial)
    theta0 = np.clip([_get(initial, n) for n, _, _ in FITTED], lo, hi)
    theta0 = np.where(theta0 > lo, theta0, lo + 0.1 * (hi - lo))  # off the bound (cg_height starts at 0)
    scale = np.abs(theta0) + 1e-3  # optimise in relative units

    def residual(z):
        pred = simulate(_with(initial, z * scale), X0, U)
        r = ((pred - Y) / SIGNAL_SCALE).ravel()
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)

    sol = least_squares(residual, theta0 / scale, bounds=(lo / scale, hi / scale), x_scale="jac", method="trf",
                        max_nfev=max_nfev)
    theta = sol.x * scale
    params = replace(_with(initial, theta), servo=servo)
    # Intervals from the residual Jacobian (in relative units, then back).
    J = sol.jac
    dof = max(len(sol.fun) - len(theta), 1)
    s2 = float(sol.fun @ sol.fun) / dof
    u_, sv, vt = np.linalg.svd(J, full_matrices=False)
    weak = sv < 1e-6 * sv[0]
    inv_sv2 = np.where(weak, 0.0, 1.0 / np.maximum(sv, 1e-300) ** 2)
    cov = (vt.T * inv_sv2) @ vt * s2
    half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0)) * scale
    in_weak = np.any(np.abs(vt[weak]) > 0.3, axis=0) if weak.any() else np.zeros(len(theta), bool)
    estimates = {}
    for i, (name, _, _) in enumerate(FITTED):
        ok = bool(half[i] <= 0.5 * abs(theta[i]) and not in_weak[i])
        estimates[name] = {"value": float(theta[i]), "ci95": [float(theta[i] - half[i]), float(theta[i] + half[i])],
                           "nominal": _get(initial, name), "identified": ok}
    pred = simulate(params, X0, U)
    return FitResult(
        params=params, estimates=estimates,
        fit_nrmse={n: float(v) for n, v in zip(SIGNALS, nrmse(pred, Y))},
        held_out_nrmse=held_out_nrmse(params, held_out),
        held_out_nrmse_nominal=held_out_nrmse(nominal or paper_nominal(), held_out),
        cost=float(sol.cost), nfev=int(sol.nfev), wall_time=time.perf_counter() - start,
    )


def car_model_hash(vehicle="paper") -> str:
    """Hash of what defines the MuJoCo plant: the car XML, the tyre coefficients and, for a car
    other than the paper's, its :class:`~tasks.vehicles.Vehicle`."""
    car = vehicles.vehicle(vehicle)
    h = hashlib.sha256(CAR_XML.read_bytes())
    h.update(repr((FRONT.to_dict(), REAR.to_dict())).encode())
    if car != vehicles.PAPER:
        h.update(repr(car.to_dict()).encode())
    return h.hexdigest()[:16]


def paper_nominal(vehicle="paper") -> BicycleParams:
    """The paper's model with textbook numbers, the baseline a fit must beat: identical
    front and rear tyres of 60 kN/rad per axle (the cornering stiffness of the paper's sample curve), peak mu = 1,
    drag 0.4 N s^2/m^2, no rolling resistance. For another car: its mass, axles and drag, and
    tyres with the same cornering stiffness per unit axle load (60 kN/rad at 3.19 kN)."""
    from tasks.tyre import MagicFormula

    car = vehicles.vehicle(vehicle)
    d_ref = 650.0 * 9.81 / 2
    if car == vehicles.PAPER:
        axle = MagicFormula(B=60000.0 / (1.3 * d_ref), C=1.3, D=d_ref, E=-1.0)
        return replace(BicycleParams(), front=axle, rear=axle, rolling=0.0)
    base = nominal_params(car)
    front, rear = car.axle_loads()
    B = 60000.0 / (1.3 * d_ref)
    return replace(base, front=MagicFormula(B=B, C=1.3, D=front, E=-1.0), rear=MagicFormula(B=B, C=1.3, D=rear, E=-1.0),
                   yaw_inertia=car.mass * car.l_f * car.l_b, rolling=0.0)


def drive_manoeuvres(seed: int = 0, quick: bool = False, tyres: str = "magic_formula", vehicle="paper",
                     perturbed=None, progress=None, share: float = 1.0) -> tuple[list[Record], list[Record]]:
    """The fitting and held-out records: :func:`excitation_set` and :func:`validation_set` (3 with
    ``quick``, else 6) driven in MuJoCo on ``vehicle``; ``perturbed(i, track)``: manoeuvre ``i``'s
    perturbed car (:func:`run_manoeuvre`). ``progress`` runs to ``share`` over the drives."""
    fitting = excitation_set(seed, quick)
    held = validation_set(seed + 1000, 3 if quick else 6)
    manoeuvres = [*fitting, *held]
    records = []
    for i, m in enumerate(manoeuvres):
        car = (lambda track, i=i: perturbed(i, track)) if perturbed is not None else None
        try:
            records.append(run_manoeuvre(m, tyres, vehicle, perturbed=car))
        except tasks.car.PhysicsError as e:
            raise ValueError(f"manoeuvre {m.name!r} crashed the simulation: {e}") from None
        if progress is not None:
            progress(share * (i + 1) / len(manoeuvres))
    return records[:len(fitting)], records[len(fitting):]


STEERING_MODELS = ("servo", "command")  # the identified servo in the surrogate; the command as the angle (the paper's)


def check_steering_model(steering: str) -> str:
    if steering not in STEERING_MODELS:
        raise ValueError(f"steering must be one of {STEERING_MODELS}, got {steering!r}")
    return steering


def identify(seed: int = 0, quick: bool = False, tyres: str = "magic_formula", progress=None,
             vehicle="paper", steering: str = "servo") -> tuple[FitResult, dict]:
    """Run the manoeuvres in MuJoCo on the car ``vehicle``, fit, validate; returns the fit and
    ``surrogate.json``'s content. ``steering``: ``"servo"`` identifies the steering path first
    and fits the body behind it (the surrogate carries the servo); ``"command"`` is the paper's
    model (the command is the wheel angle)."""
    import mujoco

    check_steering_model(steering)
    car = vehicles.vehicle(vehicle)
    records, held_records = drive_manoeuvres(seed, quick, tyres, car, progress=progress, share=0.95)  # then the fits
    steering_report = fit_steering(records)
    servo = servo_of(steering_report)
    result = fit(records, held_records, initial=nominal_params(car), nominal=paper_nominal(car),
                 max_nfev=QUICK_FIT_EVALUATIONS if quick else FIT_EVALUATIONS,
                 servo=servo if steering == "servo" else None)
    # The other steering model fitted on the same data (on --quick's budget): how much of the yaw
    # inertia the paper's model makes up for the servo's lag (issue 18), or what the servo would give.
    other = "command" if steering == "servo" else "servo"
    alternative = fit(records, held_records, initial=nominal_params(car), nominal=paper_nominal(car),
                      max_nfev=QUICK_FIT_EVALUATIONS, servo=servo if other == "servo" else None)
    steering_report.update(
        in_surrogate=steering == "servo", yaw_inertia=result.params.yaw_inertia,
        car_yaw_inertia=nominal_params(car).yaw_inertia,
        other_model={"steering": other, "yaw_inertia": alternative.params.yaw_inertia,
                     "held_out_nrmse": alternative.held_out_nrmse},
        example=steering_example(records[0], held_records[0], servo,
                                 {steering: result.params, other: alternative.params}))
    jacobians = compare_jacobians(result.params, tyres, car)
    if progress is not None:
        progress(1.0)
    doc = {
        "params": result.params.to_dict(),
        "estimates": result.estimates,
        "report": {
            "fit_nrmse": result.fit_nrmse,
            "held_out_nrmse": result.held_out_nrmse,
            "held_out_nrmse_paper_nominal": result.held_out_nrmse_nominal,
            "targets": {"rho": 0.05, "v": 0.02, "beta": 0.15},
            "cost": result.cost, "nfev": result.nfev, "fit_wall_time_s": result.wall_time,
            "residual": "multiple shooting, 1 s windows, open-loop from measured states",
            "nrmse": "RMSE / (max - min) of the MuJoCo signal, whole held-out records open-loop",
            "jacobian_comparison": jacobians,
            "steering": steering_report,
        },
        "provenance": {
            "mujoco": mujoco.__version__, "car_model_hash": car_model_hash(car), "tyres": tyres, "seed": seed,
            "steering": steering,
            "vehicle": car.to_dict(),
            "manoeuvres": [r.name for r in records], "held_out": [r.name for r in held_records],
            "simulated_seconds": float(sum(len(r.R) for r in (*records, *held_records)) * CONTROL_TIMESTEP),
        },
    }
    return result, doc


# -- the steering path ----------------------------------------------------------------------


def fit_steering(records: list[Record]) -> dict:
    """The steering path identified from the records' commanded and measured steering
    (:class:`~dhp.surrogate.servo.Servo`; the slew limit is the car's known one): the servo's
    time constant with its 95 % interval, and a dead time in whole control periods (the command
    waiting before it reaches the servo; 0-``MAX_DEAD_TIME``, the one that fits best), with the
    NRMSE of the measured angle."""
    with_angle = [r for r in records if r.steer is not None]
    if not with_angle:
        raise ValueError("no record holds the measured steering angle")
    T = max(len(r.steer) for r in with_angle)  # shorter records padded with their last command, not scored
    commands = np.array([np.pad(r.u[:, 0], (0, T - len(r.u)), mode="edge") for r in with_angle])
    measured = np.array([np.pad(r.steer, (0, T - len(r.steer)), mode="edge") for r in with_angle])
    scored = np.arange(T)[None, :] < np.array([len(r.steer) for r in with_angle])[:, None]
    best = None
    for dead in range(MAX_DEAD_TIME + 1):
        def residual(z, dead=dead):
            return (Servo(float(z[0]), dead).response(commands)[0] - measured)[scored]

        sol = least_squares(residual, x0=[0.02], bounds=([1e-3], [0.5]), x_scale=[0.01])
        if best is None or sol.cost < best[1].cost:
            best = (dead, sol)
    dead, sol = best
    tau = float(sol.x[0])
    dof = max(len(sol.fun) - 1, 1)
    half = 1.96 * float(np.sqrt(float(sol.fun @ sol.fun) / dof / max(float(sol.jac[:, 0] @ sol.jac[:, 0]), 1e-300)))
    angles = Servo(tau, dead).response(commands)[0]
    return {"time_constant_s": tau, "ci95": [tau - half, tau + half], "dead_time_s": dead * CONTROL_TIMESTEP,
            "slew_rate_rad_s": Servo(tau).slew_rate,
            "nrmse": float(nrmse(angles[scored][:, None], measured[scored][:, None])[0]),
            "model": "the command waits dead_time_s, its target slews at slew_rate every 2 ms, the wheels follow "
                     "it with a first-order lag"}


EXAMPLE_SECONDS = 3.0  # of each record in the report's example (what figures.steering_servo draws)


def steering_example(record: Record, held: Record, servo: Servo, models: dict[str, BicycleParams]) -> dict:
    """The first ``EXAMPLE_SECONDS`` of a fitting record's steering (the command, MuJoCo's wheel
    angle, the servo's) and of a held-out record's yaw rate (MuJoCo's, and each model's open-loop
    prediction from its first state): what the two steering models look like against the car."""
    n = min(int(round(EXAMPLE_SECONDS / CONTROL_TIMESTEP)), len(record.u))
    m = min(int(round(EXAMPLE_SECONDS / CONTROL_TIMESTEP)), len(held.u))
    yaw = {name: simulate(p, held.R[:1, :3], body_inputs([held], p.servo)[0].u[None])[0, :m, 2].tolist()
           for name, p in models.items()}
    return {"record": record.name, "time": (CONTROL_TIMESTEP * np.arange(1, n + 1)).tolist(),
            "command": record.u[:n, 0].tolist(), "measured": record.steer[:n].tolist(),
            "servo": servo.response(record.u[None, :n, 0])[0][0].tolist(),
            "held_out": held.name, "held_out_time": (CONTROL_TIMESTEP * np.arange(m)).tolist(),
            "yaw_rate_mujoco": held.R[:m, 2].tolist(), "yaw_rate": yaw}


def servo_of(steering: dict) -> Servo:
    """The :class:`~dhp.surrogate.servo.Servo` of :func:`fit_steering`'s result."""
    return Servo(time_constant=float(steering["time_constant_s"]),
                 dead_time=int(round(steering["dead_time_s"] / CONTROL_TIMESTEP)),
                 slew_rate=float(steering["slew_rate_rad_s"]))


def with_servo(record: Record, servo: Servo) -> Record:
    """``record`` with the angle ``servo`` puts on the wheels in each period (from rest at the
    record's start) as its steering input: what the single-track body behind the servo sees."""
    u = record.u.copy()
    u[:, 0] = servo.response(record.u[None, :, 0])[1][0]
    return replace(record, u=u)


def body_inputs(records: list[Record], servo: Servo | None) -> list[Record]:
    """The records as the single-track body sees them: through ``servo``, or as they are."""
    return list(records) if servo is None else [with_servo(r, servo) for r in records]


# -- the surrogate's Jacobians against MuJoCo's ------------------------------------------

OPERATING_POINTS = (("straight", 20.0, 0.0), ("straight", 40.0, 0.0), ("cornering", 20.0, 4.0),
                    ("cornering", 40.0, 4.0))  # (kind, speed m/s, lateral acceleration m/s^2)
_R_COORDS = (0, 1, 2, 3, 4)  # beta, v, rho, y_e, psi_e: the coordinates a perturbation can move


def mujoco_transition_jacobians(speed: float, lat_acc: float, tyres: str = "magic_formula", eps: float = 1e-4,
                                vehicle="paper"):
    """``dR'/dR`` (7, 7) and ``dR'/du`` (7, 2) of one 20 ms control period of the MuJoCo task,
    by central differences of the full plant (tyre forces and servos included), plus the
    operating point ``(R, u)``.

    Why not ``mujoco.mjd_transitionFD`` alone: it differentiates one 2 ms ``mj_step`` with
    ``xfrc_applied`` held fixed, so it cannot see the Magic Formula forces this
    testbed applies from Python before every step; and its state is MuJoCo's 2 nv
    coordinates, not R. Perturbing the MuJoCo state along each coordinate of R (the
    chassis velocity's direction and size, the yaw rate, the lateral position, the
    heading with the velocity) and stepping the real plant gives the derivative DHP's
    model is meant to stand in for.
    """
    track = Track.from_segments([(3000.0, 0.0)])
    env = tasks.load("drive", track=track, speed=speed, tyres=tyres, crash_lateral_error=None,
                     environment_kwargs={"time_limit": 60.0}, vehicle=vehicle)
    physics = env.physics
    env.reset()
    delta = 1.3 * env.physics.wheelbase * lat_acc / speed ** 2
    for _ in range(300):  # settle 6 s at the operating point
        ts = env.step(np.array([delta, SpeedHold()(speed, physics.speed())]))
    u0 = np.array(physics.command())
    base = physics.snapshot()

    def step_from(perturb, u):
        physics.restore(base)
        perturb()
        physics.forward()
        ts = env.step(u)
        return ts.observation["state"].copy()

    def move(coord, h):
        return lambda: physics.perturb(physics.PERTURBATIONS[coord], h)

    scales = {0: 1e-3, 1: 1e-2, 2: 1e-3, 3: 1e-3, 4: 1e-3}
    dR = np.zeros((7, 7))
    for c in _R_COORDS:
        h = scales[c]
        dR[:, c] = (step_from(move(c, h), u0) - step_from(move(c, -h), u0)) / (2 * h)
    du = np.zeros((7, 2))
    for j, h in enumerate((1e-4, 1e-3)):
        e = np.zeros(2)
        e[j] = h
        dR_plus = step_from(lambda: None, u0 + e)
        dR_minus = step_from(lambda: None, u0 - e)
        du[:, j] = (dR_plus - dR_minus) / (2 * h)
    physics.restore(base)
    R0 = ts.observation["state"].copy()
    return dR, du, R0, u0


def compare_jacobians(params: BicycleParams, tyres: str = "magic_formula", vehicle="paper") -> list[dict]:
    """The surrogate's exact Jacobians against MuJoCo's at ``OPERATING_POINTS``.

    Reported per point: the relative Frobenius error of ``dR'/dR`` over the rows and columns
    of (beta, v, rho, y_e, psi_e) and of ``dR'/du`` over those rows, and both matrices.
    """
    from dhp.surrogate.bicycle import Roads, Surrogate

    rows = []
    for kind, speed, lat in OPERATING_POINTS:
        mj_R, mj_u, R0, u0 = mujoco_transition_jacobians(speed, lat, tyres, vehicle=vehicle)
        sur = Surrogate(params, Roads([Track.from_segments([(3000.0, 0.0)])]), v_hat=speed)
        X = sur.start()
        X[0, :6] = R0[0], R0[1], R0[2], 100.0, R0[3], R0[4]
        X[0, 6:] = u0[0]  # a servo (if any) holding the operating point's angle, as MuJoCo's has settled
        tr = sur.step(X, u0[None], jac=True)
        idx = list(_R_COORDS)
        a, b = tr.dR_dR[0][np.ix_(idx, idx)], mj_R[np.ix_(idx, idx)]
        c, d = tr.dR_du[0][idx], mj_u[idx]
        rows.append({
            "point": f"{kind} {speed:.0f} m/s", "speed": speed, "lat_acc": lat,
            "rel_error_dR_dR": float(np.linalg.norm(a - b) / np.linalg.norm(b)),
            "rel_error_dR_du": float(np.linalg.norm(c - d) / np.linalg.norm(d)),
            "surrogate_dR_dR": a.tolist(), "mujoco_dR_dR": b.tolist(),
            "surrogate_dR_du": c.tolist(), "mujoco_dR_du": d.tolist(),
        })
    return rows
