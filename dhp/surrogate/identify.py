"""Identify the surrogate's parameters from MuJoCo data, and prove the fit on unseen data.

1. Excitation manoeuvres in the MuJoCo task (a long straight road, crash
   termination off): steering steps and ramps to tyre saturation, sine sweeps,
   throttle and brake steps, coast-down, 15-45 m/s, both directions, and small steering
   steps every period (a PRBS: the servo's response within a period); amplitudes and
   frequencies drawn from a seeded generator. Recorded: R, the commanded actions,
   the lateral acceleration, the road wheels' angle.
1b. The steering path (``fit_steering``, ``fit_compliance``): the servo (dead time, lag,
   order) and the body's deflection of the wheels, from the commanded and measured angles.
1c. The drive, measured in MuJoCo from steady states: its delay within a period (a slip step's
   speed response on a straight, ``fit_drive_delay``; the ``DELAYED_DRIVES`` carry it) and its steer
   of the front wheels in a turn (a slip step's wheel angle, ``fit_drive_steer``; ``drive_steer=True``).
2. Fit (``scipy.optimize.least_squares``, bounded, trust-region reflective) of the
   axle Magic Formula coefficients (B, C, D front and rear; B, D drive), drag,
   rolling resistance and yaw inertia. Residual: *multiple shooting*: every record
   is cut into 1 s windows; each window is simulated open-loop from its measured
   initial state with the recorded actions and compared with MuJoCo in sideslip,
   speed, yaw rate and lateral acceleration (each divided by a typical magnitude), the
   steering angle through the identified path (a compliance's deflection from the measured
   states).
   Mass and axle positions are the car's, known from its model (``tasks.vehicles``; the
   fit starts from :func:`~dhp.surrogate.bicycle.nominal_params` of that car, and the
   bounds of the forces and the inertia scale with its weight); the E shape
   factors stay at their nominal values (the data hardly constrain them).
3. Confidence intervals (95 %) from the residual Jacobian at the solution,
   ``cov = s^2 (J^T J)^-1``; a parameter is flagged *unidentified* when its interval's
   half-width exceeds half its value or it lies in a direction whose singular value
   is below 1e-6 of the largest.
4. Held-out manoeuvres (another seed, random multi-step inputs, never fitted):
   open-loop predictions over each whole 8 s record (the model on its own states,
   steering path included: ``predict``), NRMSE per signal
   (``RMSE / (max - min)`` of the MuJoCo signal), for the fit and for the nominal
   parameters.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

import tasks
from dhp.surrogate import kernels
from dhp.surrogate.bicycle import BicycleParams, nominal_params, step_world, world_derivatives
from dhp.surrogate.servo import COMPLIANCE_FEATURES, MAX_DEAD_TIME, Compliance, Servo, compliance_features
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
# The drive: "command" (the tyres see the commanded slip: the paper's model), "give" (the front
# wheels' speed servo gives way, ``BicycleParams.drive_give_speed`` fitted beside ``FITTED``),
# "lagged" (the give, and each slip command reaching the tyres ``BicycleParams.drive_delay`` into
# its period, measured from MuJoCo's step response: :func:`fit_drive_delay`; needs a steering servo)
# or "delayed" (the delay without the give: every identification target met, docs/IDENTIFICATION.md).
DRIVE_MODELS = ("command", "give", "lagged", "delayed")
GIVE_DRIVES = ("give", "lagged")  # the drive models that fit the give
DELAYED_DRIVES = ("lagged", "delayed")  # the drive models that carry the measured delay (a state beside a servo's)
DRIVE_GIVE = ("drive_give_speed", 0.0, 20.0)


def fitted_parameters(drive: str = "command") -> tuple:
    """``FITTED``, and with ``drive`` in ``GIVE_DRIVES`` the drive servo's give speed (m/s) too."""
    if drive not in DRIVE_MODELS:
        raise ValueError(f"drive must be one of {DRIVE_MODELS}, got {drive!r}")
    return FITTED + ((DRIVE_GIVE,) if drive in GIVE_DRIVES else ())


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
    # Small steering steps every period (a pseudo-random binary sequence about a gentle turn): the
    # servo's response within a period, which the slew-limited steps and ramps above cannot show
    # (a first- and a second-order servo of the same lag fit them alike).
    bits = rng.choice([-1.0, 1.0], PRBS_PERIODS)
    hold = _hold(30.0)
    out.append(Manoeuvre("steer_prbs_30", 30.0, PRBS_PERIODS * CONTROL_TIMESTEP, lambda t, o, b=bits, h=hold: np.array(
        [PRBS_OFFSET + PRBS_AMPLITUDE * b[min(int(t / CONTROL_TIMESTEP + 1e-9), len(b) - 1)], h(o)])))
    return out


PRBS_PERIODS, PRBS_OFFSET, PRBS_AMPLITUDE = 200, 0.004, 0.0015  # 4 s; rad: below a period's slew when one bit flips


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
    return run_manoeuvres([m], tyres, vehicle, None if perturbed is None else [perturbed])[0]


def run_manoeuvres(ms: list[Manoeuvre], tyres: str = "magic_formula", vehicle="paper", perturbed=None,
                   progress=None) -> list[Record]:
    """:func:`run_manoeuvre` for every manoeuvre of ``ms``, the cars driven together
    (:class:`tasks.batch.Batch`): the same records, bit for bit. ``perturbed``: one
    ``perturbed(track)`` per manoeuvre, or None; ``progress(fraction)`` after each control step."""
    from tasks.batch import Batch

    cars = []
    for i, m in enumerate(ms):
        track = Track.from_segments([(max(60.0 * m.duration, 100.0), 0.0)])
        physics, applied, sensed = perturbed[i](track) if perturbed is not None else (None, None, None)
        env = tasks.load("drive", track=track, speed=float(np.clip(m.speed, 5.0, 45.0)), tyres=tyres,
                         vehicle=vehicle, crash_lateral_error=None,
                         environment_kwargs={"time_limit": m.duration + 1.0}, physics=physics)
        cars.append((env, applied, sensed, int(round(m.duration / CONTROL_TIMESTEP))))
    rows = [([], [], [], []) for _ in ms]  # R, U, lateral acceleration, steering angle per manoeuvre
    total = max(steps for *_, steps in cars)
    with Batch([env for env, *_ in cars]) as batch:
        steps = batch.reset()
        driving = list(range(len(ms)))
        for k in range(total):
            driving = [i for i in driving if k < cars[i][3]]
            if not driving:
                break
            actions = []
            for i in driving:
                env, applied, sensed, _ = cars[i]
                obs = steps[i].observation
                state = obs["state"] if sensed is None else sensed(obs["state"])
                u = np.asarray(ms[i].inputs(k * CONTROL_TIMESTEP, {**obs, "state": state}), dtype=float)
                R, U, A, _ = rows[i]
                R.append(state)
                A.append(obs["lateral_acceleration"][0])
                U.append(u)
                actions.append(u if applied is None else applied(u))
            try:
                stepped = batch.step(actions, which=driving)
            except tasks.car.PhysicsError as e:
                name = ms[e.car].name if hasattr(e, "car") else "?"
                raise ValueError(f"manoeuvre {name!r} crashed the simulation: {e}") from None
            for i, ts in zip(driving, stepped):
                steps[i] = ts
                rows[i][3].append(float(np.mean(cars[i][0].physics.steering_angles())))
            driving = [i for i in driving if not steps[i].last()]
            if progress is not None:
                progress((k + 1) / total)
    return [Record(m.name, *(np.array(a) for a in r)).check() for m, r in zip(ms, rows)]


# -- the fit ---------------------------------------------------------------------------


def _get(p: BicycleParams, name: str) -> float:
    obj, _, attr = name.rpartition(".")
    return float(getattr(getattr(p, obj), attr) if obj else getattr(p, attr))


def _with(p: BicycleParams, theta: np.ndarray, names=FITTED) -> BicycleParams:
    changes: dict = {}
    for (name, _, _), value in zip(names, theta):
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
    the whole drive in one compiled call (``dhp.surrogate.kernels.simulate_windows``: many starts
    on every thread, the same numbers) or step by step
    on the numpy reference."""
    if backend == "compiled":  # any other name: the reference's functions check it
        X0, U = (np.ascontiguousarray(a, dtype=float) for a in (X0, U))
        return kernels.simulate_windows(kernels.pack(p), X0, U, CONTROL_TIMESTEP)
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


def predict(p: BicycleParams, record: Record) -> np.ndarray:
    """Open-loop prediction (T, 4) of ``record`` from its first state under its commands,
    through ``p``'s steering path (and its drive delay). A compliance deflects the wheels by the
    model's own body state, so that model runs period by period (its servo and body stepped in
    turn); the others turn the commands into angles first and run in one compiled call."""
    servo = p.servo
    record = delayed_drive(record, p.drive_delay / CONTROL_TIMESTEP)
    if servo is None or servo.compliance is None:
        return simulate(p, record.R[:1, :3], body_inputs([record], servo)[0].u[None])[0]
    X = np.zeros((1, 6))
    X[0, :3] = record.R[0, :3]
    state = servo.rest(1, body=X[:, :3])
    out = np.empty((len(record.u), 4))
    for k in range(len(record.u)):
        wheel, state = servo.step(state, record.u[k:k + 1, 0], body=X[:, :3])
        u = np.array([[wheel[0], record.u[k, 1]]])
        xdot, _ = world_derivatives(p, X, u)
        out[k] = X[0, 0], X[0, 1], X[0, 2], X[0, 1] * (xdot[0, 0] + X[0, 2])
        X = step_world(p, X, u)
    return out


def held_out_nrmse(p: BicycleParams, records: list[Record]) -> dict:
    """Open-loop prediction of each whole record from its first state (through ``p``'s
    steering path, if it has one: :func:`predict`)."""
    pred = [predict(p, r) for r in records]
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


def bounds(initial: BicycleParams, names=FITTED) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of ``names`` (default ``FITTED``) for a car like ``initial``: forces scale with
    its weight, the yaw inertia with ``m l_f l_b`` (the paper's car: ``FITTED`` as written)."""
    ref = BicycleParams()
    weight = initial.mass / ref.mass
    inertia = initial.mass * initial.l_f * initial.l_b / (ref.mass * ref.l_f * ref.l_b)
    factor = np.array([weight if name.endswith(".D") or name == "rolling" else
                       inertia if name == "yaw_inertia" else 1.0 for name, _, _ in names])
    lo = np.array([b[1] for b in names]) * factor
    hi = np.array([b[2] for b in names]) * factor
    return lo, hi


def fit(records: list[Record], held_out: list[Record], initial: BicycleParams | None = None,
        nominal: BicycleParams | None = None, max_nfev: int = FIT_EVALUATIONS, servo: Servo | None = None,
        drive: str = "command", drive_delay: float = 0.0) -> FitResult:
    """Fit ``FITTED`` parameters (and the ``drive`` model's: :func:`fitted_parameters`; a
    ``drive_delay`` in s, known, is put on the body's inputs and carried by the parameters) by
    multiple shooting from ``initial`` (default: the paper's
    car); score on ``held_out``, beside ``nominal`` (default: :func:`paper_nominal`). With a
    ``servo`` (:func:`fit_steering`'s) the body is fitted on the angles it puts on the wheels
    and the parameters carry it; without, the command is the angle (the paper's model). A
    servo's compliance deflects those angles by the records' measured states while fitting
    (the deflection's own fit, :func:`fit_compliance`, is on measured states too); the held-out
    score runs the model on its own states (:func:`predict`)."""
    if not records:
        raise ValueError("no fitting records")
    if not held_out:
        raise ValueError("no held-out records")
    for r in (*records, *held_out):
        r.check()
    names = fitted_parameters(drive)
    start = time.perf_counter()
    initial = replace(initial or BicycleParams(), servo=None)
    steps = int(round(WINDOW / CONTROL_TIMESTEP))
    X0, U, Y = _windows(body_inputs(records, servo, drive_delay / CONTROL_TIMESTEP), steps)
    lo, hi = bounds(initial, names)
    theta0 = np.clip([_get(initial, n) for n, _, _ in names], lo, hi)
    theta0 = np.where(theta0 > lo, theta0, lo + 0.1 * (hi - lo))  # off the bound (cg_height, the give start at 0)
    scale = np.abs(theta0) + 1e-3  # optimise in relative units

    def residual(z):
        pred = simulate(_with(initial, z * scale, names), X0, U)
        r = ((pred - Y) / SIGNAL_SCALE).ravel()
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)

    sol = least_squares(residual, theta0 / scale, bounds=(lo / scale, hi / scale), x_scale="jac", method="trf",
                        max_nfev=max_nfev)
    theta = sol.x * scale
    params = replace(_with(initial, theta, names), servo=servo, drive_delay=float(drive_delay))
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
    for i, (name, _, _) in enumerate(names):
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
                     perturbed=None, progress=None, share: float = 1.0,
                     workers: int = 1) -> tuple[list[Record], list[Record]]:
    """The fitting and held-out records: :func:`excitation_set` and :func:`validation_set` (3 with
    ``quick``, else 6) driven in MuJoCo on ``vehicle``, together (:func:`run_manoeuvres`), or with
    ``workers`` > 1 split between that many processes (each driving its share together; not for a
    perturbed car); ``perturbed(i, track)``: manoeuvre ``i``'s perturbed car (:func:`run_manoeuvre`).
    ``progress`` runs to ``share`` over the drives. The same records either way."""
    fitting, held = _manoeuvres(seed, quick)
    manoeuvres = [*fitting, *held]
    if workers > 1 and perturbed is None:
        shares = [list(range(k, len(manoeuvres), workers)) for k in range(workers)]
        records = [None] * len(manoeuvres)
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_drive_share, seed, quick, indices, tyres, vehicle) for indices in shares]
            for indices, future in zip(shares, futures):
                for i, record in zip(indices, future.result()):
                    records[i] = record
                if progress is not None:
                    progress(share * sum(r is not None for r in records) / len(records))
    else:
        cars = None if perturbed is None else [(lambda track, i=i: perturbed(i, track)) for i in range(len(manoeuvres))]
        records = run_manoeuvres(manoeuvres, tyres, vehicle, perturbed=cars,
                                 progress=None if progress is None else (lambda f: progress(share * f)))
    return records[:len(fitting)], records[len(fitting):]


def _manoeuvres(seed: int, quick: bool) -> tuple[list[Manoeuvre], list[Manoeuvre]]:
    """The fitting and the held-out manoeuvres of :func:`drive_manoeuvres`."""
    return excitation_set(seed, quick), validation_set(seed + 1000, 3 if quick else 6)


def _drive_share(seed: int, quick: bool, indices: list[int], tyres: str, vehicle) -> list[Record]:
    """A process's share of :func:`drive_manoeuvres` (its manoeuvres built anew: they hold closures)."""
    manoeuvres = [m for ms in _manoeuvres(seed, quick) for m in ms]
    return run_manoeuvres([manoeuvres[i] for i in indices], tyres, vehicle)


# The surrogate's steering: the identified servo and the body's deflection of the wheels (its
# compliance) in the model; the servo alone; the command as the wheel angle (the paper's model).
STEERING_MODELS = ("compliant", "servo", "command")
DEFAULT_STEERING = "compliant"
# The drive's steer of the wheels in a turn (BicycleParams.drive_steer, measured: fit_drive_steer) in the
# model; False (the default) is the paper's single-track model. On, every identification target is met,
# but the tunings on it measured so far trade the evaluation set's J against the sweep's pass rate
# (docs/IDENTIFICATION.md, "The drive steers the wheels").
DEFAULT_DRIVE_STEER = False


def check_steering_model(steering: str) -> str:
    if steering not in STEERING_MODELS:
        raise ValueError(f"steering must be one of {STEERING_MODELS}, got {steering!r}")
    return steering


def check_drive_model(drive: str, steering: str = DEFAULT_STEERING) -> str:
    """``drive`` one of ``DRIVE_MODELS`` and ``steering`` one of ``STEERING_MODELS``; the
    ``DELAYED_DRIVES`` need a steering servo (its states carry the drive's last slip)."""
    fitted_parameters(drive)
    if check_steering_model(steering) == "command" and drive in DELAYED_DRIVES:
        raise ValueError(f"drive {drive!r} needs a steering servo (steering 'compliant' or 'servo'): the drive's last "
                         "slip is state beside the servo's, which steering 'command' has none of")
    return drive


def identify(seed: int = 0, quick: bool = False, tyres: str = "magic_formula", progress=None,
             vehicle="paper", steering: str = DEFAULT_STEERING, workers: int = 1,
             drive: str = "command", drive_steer: bool = DEFAULT_DRIVE_STEER) -> tuple[FitResult, dict]:
    """Run the manoeuvres in MuJoCo on the car ``vehicle``, fit, validate; returns the fit and
    ``surrogate.json``'s content. ``steering`` (``STEERING_MODELS``): ``"compliant"`` identifies
    the steering path (the servo, then the body's deflection of the wheels) and fits the body
    behind it; ``"servo"`` the servo alone; ``"command"`` is the paper's model (the command is
    the wheel angle). ``drive`` (``DRIVE_MODELS``): ``"give"`` also fits the give of the front
    wheels' speed servo (:func:`fitted_parameters`), ``"lagged"`` that and the drive's delay
    within a period (measured: :func:`fit_drive_delay`; the models with a servo carry it),
    ``"delayed"`` the delay alone. The
    report holds the drive's step response, MuJoCo's against the model's. ``drive_steer``: the
    drive's steer of the wheels in a turn in the model (every steering model), measured
    (:func:`fit_drive_steer`) before the body is fitted with it; False (the default) is the paper's.
    ``workers``: processes driving the manoeuvres (:func:`drive_manoeuvres`)."""
    import mujoco

    check_drive_model(drive, steering)  # and the steering model
    car = vehicles.vehicle(vehicle)
    records, held_records = drive_manoeuvres(seed, quick, tyres, car, progress=progress, share=0.95,
                                             workers=workers)  # then the fits
    steering_report = fit_steering(records)
    steering_report["compliance"] = fit_compliance(records, servo_of(steering_report))
    servos = {"compliant": servo_of(steering_report), "servo": servo_of(steering_report).without_compliance(),
              "command": None}

    responses = [mujoco_drive_response(v, tyres, car) for v in DRIVE_DELAY_SPEEDS]  # the report's, and the delay's
    drive_report = {"model": drive, **(fit_drive_delay(responses) if drive in DELAYED_DRIVES else {})}
    if drive_steer:
        drive_report["steer"] = fit_drive_steer(tyres, car)
    initial = replace(nominal_params(car), drive_steer=drive_report["steer"]["drive_steer_s"] if drive_steer else 0.0)

    def fitted(model, max_nfev):
        delayed = drive in DELAYED_DRIVES and servos[model] is not None  # the delay is state beyond the body's
        return fit(records, held_records, initial=initial, nominal=paper_nominal(car),
                   max_nfev=max_nfev, servo=servos[model], drive=drive,
                   drive_delay=drive_report["delay_s"] if delayed else 0.0)

    result = fitted(steering, QUICK_FIT_EVALUATIONS if quick else FIT_EVALUATIONS)
    # The other steering models fitted on the same data (on --quick's budget): how much of the yaw
    # inertia the paper's model makes up for the servo's lag and the deflection (issue 18).
    others = {model: fitted(model, QUICK_FIT_EVALUATIONS) for model in STEERING_MODELS if model != steering}
    steering_report.update(
        model=steering, in_surrogate=steering != "command", yaw_inertia=result.params.yaw_inertia,
        car_yaw_inertia=nominal_params(car).yaw_inertia,
        other_models={model: {"yaw_inertia": r.params.yaw_inertia, "held_out_nrmse": r.held_out_nrmse}
                      for model, r in others.items()},
        example=steering_example(records[0], held_records[0], servos["compliant"],
                                 {steering: result.params, **{m: r.params for m, r in others.items()}}))
    jacobians = compare_jacobians(result.params, tyres, car)
    drive_report["step_response"] = [{"speed": r["speed"], "slip": r["slip"], "mujoco": r["mujoco"],
                                      "surrogate": model_drive_response(result.params, r)} for r in responses]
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
            "drive": drive_report,
        },
        "provenance": {
            "mujoco": mujoco.__version__, "car_model_hash": car_model_hash(car), "tyres": tyres, "seed": seed,
            "steering": steering, "drive": drive, "drive_steer": drive_steer,
            "vehicle": car.to_dict(),
            "manoeuvres": [r.name for r in records], "held_out": [r.name for r in held_records],
            "simulated_seconds": float(sum(len(r.R) for r in (*records, *held_records)) * CONTROL_TIMESTEP),
        },
    }
    return result, doc


# -- the steering path ----------------------------------------------------------------------


SECOND_ORDER_GAIN = 0.8  # a second-order servo is kept where it leaves at most this share of the first order's residual


def fit_steering(records: list[Record]) -> dict:
    """The steering path identified from the records' commanded and measured steering
    (:class:`~dhp.surrogate.servo.Servo`; the slew limit is the car's known one): a dead time in
    whole control periods (the command waiting before it reaches the servo; 0-``MAX_DEAD_TIME``,
    the one a first-order servo fits best), then the servo fitted with the body's deflection of
    the wheels projected out (:func:`fit_compliance`'s features, at the decay they take behind
    the first-order servo: separable least squares), first and second order; the second order
    is kept where the data tell it (a residual at most ``SECOND_ORDER_GAIN`` of the first
    order's, its natural frequency's interval within a quarter of the value). Returns the lag
    behind a ramp (``time_constant_s``), the natural frequency (None: first order), 95 %
    intervals and the NRMSE of the measured angle (the servo alone; the first order's beside)."""
    with_angle = [r for r in records if r.steer is not None]
    if not with_angle:
        raise ValueError("no record holds the measured steering angle")
    T = max(len(r.steer) for r in with_angle)  # shorter records padded with their last command, not scored
    commands = np.array([np.pad(r.u[:, 0], (0, T - len(r.u)), mode="edge") for r in with_angle])
    measured = np.array([np.pad(r.steer, (0, T - len(r.steer)), mode="edge") for r in with_angle])
    scored = np.arange(T)[None, :] < np.array([len(r.steer) for r in with_angle])[:, None]

    def servo_from(z, dead, order):
        return Servo(float(z[0]), dead, natural_frequency=None if order == 1 else float(z[1]))

    def plain(z, dead, order=1):
        return (servo_from(z, dead, order).response(commands)[0] - measured)[scored]

    def fit(residual, order):
        x0, lo, hi, scale = ([0.02], [1e-3], [0.5], [0.01]) if order == 1 else \
            ([0.02, 100.0], [1e-3, Servo.FREQUENCY_RANGE[0]], [0.5, Servo.FREQUENCY_RANGE[1]], [0.01, 10.0])
        return least_squares(residual, x0=x0, bounds=(lo, hi), x_scale=scale)

    dead, first = min(((d, fit(lambda z, d=d: plain(z, d), 1)) for d in range(MAX_DEAD_TIME + 1)),
                      key=lambda ds: ds[1].cost)
    decay = fit_compliance(with_angle, servo_from(first.x, dead, 1))["decay"]

    def projected(z, order):  # the residual left once the deflection's best coefficients are taken out
        servo = servo_from(z, dead, order)
        parts = [_compliance_features(r, servo) for r in with_angle]
        A = np.concatenate([_compliance_design(F, decay) for F, _ in parts])
        e = np.concatenate([e for _, e in parts])
        return e - A @ np.linalg.lstsq(A, e, rcond=None)[0]

    one, two = fit(lambda z: projected(z, 1), 1), fit(lambda z: projected(z, 2), 2)
    w, half_w = float(two.x[1]), _intervals(two)[1][1]
    second = bool(two.cost <= SECOND_ORDER_GAIN * one.cost and half_w <= 0.25 * w
                  and w < 0.99 * Servo.FREQUENCY_RANGE[1])
    sol, order = (two, 2) if second else (one, 1)
    tau, half = float(sol.x[0]), float(_intervals(sol)[1][0])
    servo = servo_from(sol.x, dead, order)
    score = lambda s: float(nrmse(s.response(commands)[0][scored][:, None], measured[scored][:, None])[0])  # noqa: E731
    return {"order": order, "time_constant_s": tau, "ci95": [tau - half, tau + half],
            "natural_frequency_rad_s": w if second else None,
            "ci95_natural_frequency": [w - half_w, w + half_w] if second else None,
            "damping_ratio": servo.damping_ratio, "dead_time_s": dead * CONTROL_TIMESTEP,
            "slew_rate_rad_s": servo.slew_rate, "nrmse": score(servo),
            "nrmse_first_order": score(servo_from(first.x, dead, 1)),
            "second_order_tried": {"natural_frequency_rad_s": w, "ci95_half_width": float(half_w),
                                   "residual_share": float(two.cost / max(one.cost, 1e-300))},
            "model": "the command waits dead_time_s, its target slews at slew_rate every 2 ms, the wheels follow "
                     "it with a first-order lag (order 1) or as a damped second-order system (order 2)"}


def _intervals(sol) -> tuple[np.ndarray, np.ndarray]:
    """A least-squares solution's parameters and their 95 % half-widths (from its Jacobian)."""
    return sol.x, _half_widths(sol.jac, float(sol.fun @ sol.fun), len(sol.x))


def _half_widths(jac: np.ndarray, sse: float, n_params: int) -> np.ndarray:
    """95 % half-widths of least-squares estimates from the Jacobian (rows: residuals) and the
    residuals' sum of squares, with ``n_params`` parameters taken from the degrees of freedom."""
    dof = max(len(jac) - n_params, 1)
    return 1.96 * np.sqrt(np.maximum(np.diag(np.linalg.pinv(jac.T @ jac) * (sse / dof)), 0.0))


EXAMPLE_SECONDS = 3.0  # of each record in the report's example (what figures.steering_servo draws)


def steering_example(record: Record, held: Record, servo: Servo, models: dict[str, BicycleParams]) -> dict:
    """The first ``EXAMPLE_SECONDS`` of a fitting record's steering (the command, MuJoCo's wheel
    angle, the servo's) and of a held-out record's yaw rate (MuJoCo's, and each model's open-loop
    prediction from its first state): what the two steering models look like against the car."""
    n = min(int(round(EXAMPLE_SECONDS / CONTROL_TIMESTEP)), len(record.u))
    m = min(int(round(EXAMPLE_SECONDS / CONTROL_TIMESTEP)), len(held.u))
    yaw = {name: predict(p, held)[:m, 2].tolist() for name, p in models.items()}
    servo_angle = servo.response(record.u[None, :n, 0])[0][0]
    return {"record": record.name, "time": (CONTROL_TIMESTEP * np.arange(1, n + 1)).tolist(),
            "command": record.u[:n, 0].tolist(), "measured": record.steer[:n].tolist(),
            "servo": servo_angle.tolist(),
            "compliant": (servo_angle + compliance_deflection(record, servo)[:n]).tolist(),
            "held_out": held.name, "held_out_time": (CONTROL_TIMESTEP * np.arange(m)).tolist(),
            "yaw_rate_mujoco": held.R[:m, 2].tolist(), "yaw_rate": yaw}


def servo_of(steering: dict) -> Servo:
    """The :class:`~dhp.surrogate.servo.Servo` of :func:`fit_steering`'s result, with the
    compliance of :func:`fit_compliance`'s where the result holds one (``steering["compliance"]``)."""
    comp = steering.get("compliance")
    w = steering.get("natural_frequency_rad_s")  # absent in reports from before the second order
    return Servo(time_constant=float(steering["time_constant_s"]),
                 dead_time=int(round(steering["dead_time_s"] / CONTROL_TIMESTEP)),
                 slew_rate=float(steering["slew_rate_rad_s"]), natural_frequency=None if w is None else float(w),
                 compliance=None if comp is None else Compliance(tuple(comp["now"]), tuple(comp["lagged"]),
                                                                 float(comp["decay"])))


def with_servo(record: Record, servo: Servo) -> Record:
    """``record`` with the angle ``servo`` puts on the wheels in each period (from rest at the
    record's start; a compliance's deflection by the record's measured states) as its steering
    input: what the single-track body behind the servo sees."""
    u = record.u.copy()
    if servo.compliance is None:
        u[:, 0] = servo.response(record.u[None, :, 0])[1][0]
    else:
        u[:, 0] = servo.drive(record.u[:, 0], record.R[:, :3])[0]
    return replace(record, u=u)


def body_inputs(records: list[Record], servo: Servo | None, drive_share: float = 0.0) -> list[Record]:
    """The records as the single-track body sees them: through ``servo``, or as they are, and
    with a drive acting ``drive_share`` of each period late (:func:`delayed_drive`)."""
    records = [delayed_drive(r, drive_share) for r in records]
    return records if servo is None else [with_servo(r, servo) for r in records]


def delayed_drive(record: Record, share: float) -> Record:
    """``record`` with the slip the body sees in each period when the drive acts ``share`` of it
    late (``dhp.surrogate.kernels.drive_slip``; before the first command, the first: the records
    start settled); ``share`` 0: as it is."""
    if share <= 0:
        return record
    u = record.u.copy()
    before = np.concatenate([u[:1, 1], u[:-1, 1]])
    u[:, 1] = kernels.drive_slip(np.ascontiguousarray(u[:, 1]), before, float(share))
    return replace(record, u=u)


# -- the wheels pushed off the servo's angle by the body: compliance ------------------------

COMPLIANCE_NOW: tuple[str, ...] = ()  # features on the period's own value (none: docs/IDENTIFICATION.md)
COMPLIANCE_DECAYS = tuple(np.round(np.arange(0.0, 0.951, 0.05), 2))  # the lag's decay per period, searched


def _compliance_features(record: Record, servo: Servo) -> tuple[np.ndarray, np.ndarray]:
    """``f = [beta, rho / v, a]`` per period (T, 3), ``a`` the servo's applied angle, and the
    deflection to explain: MuJoCo's wheel angle minus the servo's at each period's end (T,)."""
    angles, applied = servo.without_compliance().response(record.u[None, :, 0])
    return compliance_features(record.R[:, :3], applied[0]), record.steer - angles[0]


def _lagged(F: np.ndarray, decay: float) -> np.ndarray:
    """``L`` before each period (as :meth:`Servo.drive` holds it): the features at rest (the
    first period's body, a straight wheel), then ``L <- decay L + (1 - decay) f``."""
    L = np.empty_like(F)
    L[0] = F[0, 0], F[0, 1], 0.0
    for k in range(1, len(F)):
        L[k] = decay * L[k - 1] + (1.0 - decay) * F[k - 1]
    return L


def _kept(now: tuple[str, ...]) -> np.ndarray:
    """Which of ``[f, L]``'s six columns a compliance fits: the features named in ``now``, every lag."""
    return np.array([f in now for f in COMPLIANCE_FEATURES] + [True] * len(COMPLIANCE_FEATURES))


def _compliance_design(F: np.ndarray, decay: float, now: tuple[str, ...] = COMPLIANCE_NOW) -> np.ndarray:
    """The fitted columns of ``[f, L]`` for features ``F`` (T, 3)."""
    return np.column_stack([F, _lagged(F, decay)])[:, _kept(now)]


def fit_compliance(records: list[Record], servo: Servo, now: tuple[str, ...] = COMPLIANCE_NOW) -> dict:
    """The body's deflection of the wheels off ``servo``'s angle (:class:`~dhp.surrogate.servo.
    Compliance`): linear least squares of MuJoCo's wheel angle minus the servo's on the features
    and their lag, the lag's decay the best of ``COMPLIANCE_DECAYS``; the coefficients with 95 %
    intervals (from the residual's variance: the residuals are correlated in time, so the
    intervals are narrower than they should be), the angle's NRMSE with and without it and the
    share of the servo's residual it explains."""
    with_angle = [r for r in records if r.steer is not None]
    if not with_angle:
        raise ValueError("no record holds the measured steering angle")
    parts = [_compliance_features(r, servo) for r in with_angle]
    target = np.concatenate([e for _, e in parts])
    best = None
    for decay in COMPLIANCE_DECAYS:
        A = np.concatenate([_compliance_design(F, decay, now) for F, _ in parts])
        fitted, *_ = np.linalg.lstsq(A, target, rcond=None)
        sse = float(np.sum((target - A @ fitted) ** 2))
        if best is None or sse < best[0]:
            best = (sse, float(decay), fitted, A)
    sse, decay, fitted, A = best
    keep = _kept(now)
    coef, half = np.zeros(len(keep)), np.zeros(len(keep))
    coef[keep] = fitted
    half[keep] = _half_widths(A, sse, len(coef))
    measured = np.concatenate([r.steer for r in with_angle])
    servo_angle = measured - target
    ci = [[float(c - h), float(c + h)] for c, h in zip(coef, half)]
    return {"features": list(COMPLIANCE_FEATURES), "now": coef[:3].tolist(), "lagged": coef[3:].tolist(),
            "decay": decay, "ci95_now": ci[:3], "ci95_lagged": ci[3:],
            "explained": float(1.0 - sse / max(float(np.sum((target - target.mean()) ** 2)), 1e-300)),
            "nrmse": float(nrmse((servo_angle + A @ fitted)[:, None], measured[:, None])[0]),
            "nrmse_servo_alone": float(nrmse(servo_angle[:, None], measured[:, None])[0]),
            "model": "wheel = servo's angle + now . f + lagged . L, f = [beta, rho / v, servo's angle], "
                     "L <- decay L + (1 - decay) f"}


def compliance_deflection(record: Record, servo: Servo) -> np.ndarray:
    """The deflection ``servo``'s compliance gives along ``record``'s measured states (T,), zero
    without one: the angle its path puts on the wheels (:meth:`Servo.drive`) less the servo's own."""
    if servo.compliance is None:
        return np.zeros(len(record.u))
    wheels = servo.drive(record.u[:, 0], record.R[:, :3])[0]
    return wheels - servo.without_compliance().response(record.u[None, :, 0])[1][0]


# -- the surrogate's Jacobians against MuJoCo's ------------------------------------------

OPERATING_POINTS = (("straight", 20.0, 0.0), ("straight", 40.0, 0.0), ("cornering", 20.0, 4.0),
                    ("cornering", 40.0, 4.0))  # (kind, speed m/s, lateral acceleration m/s^2 asked)
# The settling steer (_settled) asks the lateral acceleration of a neutral car, so the understeering car
# reaches less at speed: 4.0 m/s^2 at 20 m/s, 3.2 at 30, 2.5 at 40 (reported: lat_acc_reached).
_R_COORDS = (0, 1, 2, 3, 4)  # beta, v, rho, y_e, psi_e: the coordinates a perturbation can move


def _settled(speed: float, lat_acc: float, tyres: str, vehicle):
    """The MuJoCo task on a long straight, settled 6 s at ``speed`` under the steady steer that asks
    ``lat_acc``: ``(env, its last time step, the command held, the physics' snapshot)``."""
    track = Track.from_segments([(3000.0, 0.0)])
    env = tasks.load("drive", track=track, speed=speed, tyres=tyres, crash_lateral_error=None,
                     environment_kwargs={"time_limit": 60.0}, vehicle=vehicle)
    physics = env.physics
    env.reset()
    delta = 1.3 * physics.wheelbase * lat_acc / speed ** 2
    for _ in range(300):
        ts = env.step(np.array([delta, SpeedHold()(speed, physics.speed())]))
    return env, ts, np.array(physics.command()), physics.snapshot()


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
    env, ts, u0, base = _settled(speed, lat_acc, tyres, vehicle)
    physics = env.physics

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


DRIVE_RESPONSE_PERIODS = 5  # control periods of the drive's step response (report.drive.step_response)


def mujoco_drive_response(speed: float, tyres: str = "magic_formula", vehicle="paper",
                          periods: int = DRIVE_RESPONSE_PERIODS, eps: float = 1e-3) -> dict:
    """The speed's response to a held step of the slip command, period by period, in MuJoCo,
    driving straight at ``speed`` from its settled state: the gain of each period's speed change,
    ``d(v_k - v_{k-1}) / d kappa`` (m/s), by central differences of ``eps`` (``mujoco``), with the
    command held before the step (``steer``, ``slip``) and the speed it starts from. A first
    period short of the next ones is the drive acting late within a period: what the one-step
    ``dR'/du`` sees of the slip (:func:`fit_drive_delay`, :func:`model_drive_response`)."""
    env, _, u0, base = _settled(speed, 0.0, tyres, vehicle)
    physics = env.physics
    v0 = physics.speed()

    def drive(du):
        physics.restore(base)
        physics.forward()
        return [v0] + [env.step(u0 + np.array([0.0, du])).observation["state"][1] for _ in range(periods)]

    return {"speed": speed, "steer": float(u0[0]), "slip": float(u0[1]), "start_speed": float(v0),
            "periods": periods, "eps": eps, "mujoco": _gains(drive, eps)}


def model_drive_response(params: BicycleParams, measured: dict) -> list[float]:
    """:func:`mujoco_drive_response`'s gains on ``params``' body with its drive (give and delay),
    from the same start under the same step (``measured``: that function's result)."""
    body, share = replace(params, servo=None), params.drive_delay / CONTROL_TIMESTEP
    v0, steer, slip0 = measured["start_speed"], measured["steer"], measured["slip"]

    def drive(du):
        X, out = np.array([[0.0, v0, 0.0, 0.0, 0.0, 0.0]]), [v0]
        slips = np.full(measured["periods"], slip0 + du)
        slips[0] = kernels.drive_slip(slips[0], slip0, share)
        for slip in slips:
            X = step_world(body, X, np.array([[steer, slip]]))
            out.append(X[0, 1])
        return out

    return _gains(drive, measured["eps"])


def _gains(drive, eps: float) -> list[float]:
    """Each period's speed change by the slip step, from ``drive(du)``'s speeds (the start first)."""
    return ((np.diff(drive(eps)) - np.diff(drive(-eps))) / (2 * eps)).tolist()


DRIVE_DELAY_SPEEDS = (20.0, 40.0)  # m/s: where the drive's delay is measured (the report's straight points)


def fit_drive_delay(responses: list[dict]) -> dict:
    """How far into each period the slip command reaches MuJoCo's tyres, from the speed's step
    responses on a straight (:func:`mujoco_drive_response`, at ``DRIVE_DELAY_SPEEDS``): a drive
    acting ``share`` of the period late gives the first period ``1 - share`` of the second's gain
    (the speed's own dynamics are slow beside one period), so ``delay = dt (1 - g_1 / g_2)``, the
    mean over the speeds. The car's tyre forces come from each physics step's measured wheel
    spin, so a new slip target reaches them one 2 ms step late (and the servo's spin-up)."""
    shares = [1.0 - r["mujoco"][0] / r["mujoco"][1] for r in responses]
    delay = float(np.clip(np.mean(shares), 0.0, 0.99) * CONTROL_TIMESTEP)
    return {"delay_s": delay, "delay_by_speed_s": [float(x * CONTROL_TIMESTEP) for x in shares]}


# Where the drive's steer is measured: a steady turn each way at 30 m/s and 4 m/s^2 asked, between the
# report's operating points (20 and 40 m/s), which check it; the wheels' answer read this many periods
# after the slip step (they overshoot for about 0.1 s, then settle).
DRIVE_STEER_POINTS = ((30.0, 4.0), (30.0, -4.0))  # (speed m/s, lateral acceleration m/s^2)
DRIVE_STEER_PERIODS = 10


def mujoco_drive_steer(speed: float, lat_acc: float, tyres: str = "magic_formula", vehicle="paper",
                       periods: int = DRIVE_STEER_PERIODS, eps: float = 1e-3) -> dict:
    """How far MuJoCo's front wheels turn (their mean angle) ``periods`` after a held step of the
    slip command in a steady turn (``lat_acc``) at ``speed``, per unit slip (central differences of
    ``eps``), with the yaw rate the turn starts from and their ratio, ``drive_steer_s`` (s; None on
    a straight, where there is no yaw rate to divide by)."""
    env, ts, u0, base = _settled(speed, lat_acc, tyres, vehicle)
    physics = env.physics
    rho = float(ts.observation["state"][2])

    def angle(du):
        physics.restore(base)
        physics.forward()
        for _ in range(periods):
            env.step(u0 + np.array([0.0, du]))
        return float(np.mean(physics.steering_angles()))

    gain = (angle(eps) - angle(-eps)) / (2 * eps)
    physics.restore(base)
    return {"speed": speed, "lat_acc": lat_acc, "yaw_rate": rho, "periods": periods,
            "angle_per_slip": gain, "drive_steer_s": gain / rho if abs(rho) > 1e-4 else None}


def fit_drive_steer(tyres: str = "magic_formula", vehicle="paper") -> dict:
    """``BicycleParams.drive_steer`` (s), measured: the wheels' turn per unit slip over the yaw
    rate (:func:`mujoco_drive_steer`), the mean over ``DRIVE_STEER_POINTS`` (both directions), in
    its range; reported per point."""
    points = [mujoco_drive_steer(speed, lat, tyres, vehicle) for speed, lat in DRIVE_STEER_POINTS]
    lo, hi = BicycleParams.RANGES["drive_steer"]
    return {"drive_steer_s": float(np.clip(np.mean([p["drive_steer_s"] for p in points]), lo, hi)),
            "by_point": points}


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
        if params.servo is not None:  # a servo holding the operating point's angle, as MuJoCo's has settled
            stop = 7 + params.servo.n_states  # then the drive's last slip (a drive delay): the operating point's
            X[0, 7:stop] = params.servo.rest(1, u0[0], body=R0[None, :3])
            X[0, 6] = params.servo.step(X[:, 7:stop], u0[:1], body=R0[None, :3])[0][0]
            X[0, stop:] = u0[1]
        tr = sur.step(X, u0[None], jac=True)
        idx = list(_R_COORDS)
        a, b = tr.dR_dR[0][np.ix_(idx, idx)], mj_R[np.ix_(idx, idx)]
        c, d = tr.dR_du[0][idx], mj_u[idx]
        rows.append({
            "point": f"{kind} {speed:.0f} m/s", "speed": speed, "lat_acc": lat,
            "lat_acc_reached": float(R0[1] * R0[2]),  # v rho: the settling steer asks lat_acc neglecting understeer
            "rel_error_dR_dR": float(np.linalg.norm(a - b) / np.linalg.norm(b)),
            "rel_error_dR_du": float(np.linalg.norm(c - d) / np.linalg.norm(d)),
            "surrogate_dR_dR": a.tolist(), "mujoco_dR_dR": b.tolist(),
            "surrogate_dR_du": c.tolist(), "mujoco_dR_du": d.tolist(),
        })
    return rows
