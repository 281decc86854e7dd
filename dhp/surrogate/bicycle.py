"""The paper's single-track ("bicycle") model as a batched surrogate with exact Jacobians.

Dynamics (Schultz et al. 2001 after Ackermann 1994; ``docs/PAPER.md`` section 2), in
the body's velocity frame::

    m v (beta_dot + rho) = F_Lf cos(delta - beta) + F_Lb cos(beta) + F_D sin(delta - beta)
    m v_dot              = F_Lf sin(beta - delta) + F_Lb sin(beta) + F_D cos(delta - beta) - F_drag
    I rho_dot            = l_f cos(delta) F_Lf - l_b F_Lb + l_f sin(delta) F_D

which is the paper's matrix product written out. Forces:

* ``F_Lf = MF_front(alpha_f)``, ``F_Lb = MF_rear(alpha_b)`` (Magic Formula, N per axle),
  perpendicular to each wheel, with slip angles
  ``alpha_f = delta - atan((v sin(beta) + l_f rho) / u_x)`` and
  ``alpha_b = -atan((v sin(beta) - l_b rho) / u_x)``, ``u_x = max(v cos(beta), v_low)``;
* ``F_D = MF_drive(kappa)`` along the front wheel heading (front-wheel drive/brake);
* ``F_drag = c_d v^2 + F_roll tanh(v / 0.5 m/s)`` along the velocity (drag and rolling
  resistance; ``F_roll = 0`` is the paper's model);
* optional longitudinal load transfer on the drive force (``cg_height h > 0``; 0 is
  the paper's model): ``F_D`` scales by ``1 - h v_dot / (g l_b)``, with ``v_dot`` from
  one fixed-point pass;
* optional give of the drive wheels' speed servo (``drive_give_speed c > 0``; 0 is the
  paper's model): the tyres see the slip ``kappa max(v, v_low) / (max(v, v_low) + c)``, not
  the commanded ``kappa``. A velocity servo of gain ``k_v`` on a wheel of radius ``r`` whose
  tyre pushes back with slip stiffness ``C`` holds the slip at ``kappa / (1 + r^2 C / (k_v v))``
  in steady state, so the servo gives way more at low speed (``c = r^2 C / k_v``);
* optional drive delay (``drive_delay d > 0``, with a steering servo; 0 is the paper's model):
  each slip command reaches the tyres ``d`` into its period, so the body sees ``(1 - d/dt)
  kappa_k + (d/dt) kappa_{k-1}`` (``dhp.surrogate.kernels.drive_slip``) and the last slip command
  is state after the servo's (``R``'s ``drive_last_slip``); ``v_dot`` in ``R`` is the period's
  end's, under ``kappa_k``. The MuJoCo car's tyres read each 2 ms physics step's wheel spin, so
  its slip acts one physics step late (``dhp.surrogate.identify.fit_drive_delay``);
* optional drive steer (``drive_steer s``, in s; 0 is the paper's model): the front wheels turn
  by ``s kappa rho`` beside the angle the steering puts on them, ``kappa`` the slip command and
  ``rho`` the yaw rate. In a turn the MuJoCo car's drive steers its wheels into the turn: a held
  slip step turns them by 0.062 rad per unit slip at 20 m/s and 4 m/s^2, 0.029 at 40 m/s (the
  yaw rate halved), none on a straight; the drive's torques act on wheels whose loads differ
  left and right, on steering joints held only so stiffly. Measured, not fitted
  (``dhp.surrogate.identify.fit_drive_steer``).

Low speed: the ``1/v`` of the sideslip equation uses ``max(v, v_low)`` and the slip
angles ``max(v cos(beta), v_low)`` (default ``v_low = 3 m/s``). Below ``v_low`` the
model is regularised, not physical; it stays finite down to standstill. The
testbed drives 15-45 m/s.

Kinematics, two flavours of the same 6-state ODE:

* ``"frenet"`` (driving along a road): ``X = [beta, v, rho, s, y_e, psi_e]`` with
  ``s_dot = v cos(beta + psi_e) / (1 - k y_e)``, ``y_e_dot = v sin(beta + psi_e)``,
  ``psi_e_dot = rho - k s_dot`` and ``k`` the road curvature at ``s`` (piecewise constant,
  so it contributes no derivative);
* ``"world"`` (the plant alone): ``X = [beta, v, rho, psi, x0, y0]`` with
  ``psi_dot = rho``, ``x0_dot = v cos(beta + psi)``, ``y0_dot = v sin(beta + psi)``.

Discrete step: classical RK4 over the 20 ms control period with the action held
(zero-order hold). The road curvature is held over the step at its mean over the
``v dt`` metres ahead, so the road's heading change during the step is exact even
where a segment boundary falls inside it (a per-stage lookup of a piecewise
constant curvature would make the step only first-order accurate there). The Jacobians
of the discrete map are exact: the tangent is propagated through the four stages
(forward mode, :mod:`dhp.surrogate.dual`). ``tests/test_bicycle.py`` shows the step's error
against a 0.1 ms reference.

The steering: the paper's model takes the command as the front wheel angle. With
``params.servo`` (:mod:`dhp.surrogate.servo`, identified from MuJoCo) the command goes
through the car's steering path (dead time, slew, lag) first and the body holds the angle it
applies; the servo's states join ``X`` and ``R`` (:class:`Surrogate`).

Two backends compute all of this: ``"compiled"`` (the default: :mod:`dhp.surrogate.kernels`
and ``tasks.road_kernels``, numba) and ``"numpy"`` (the code below, the reference);
``tests/test_kernels.py`` holds them equal within 1e-9.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from dhp import io
from dhp.surrogate import dual, kernels
from dhp.surrogate.dual import Dual
from dhp.surrogate.servo import APPLIED, Servo
from dhp.surrogate.servo import compose as servo_compose
from tasks import road_kernels, vehicles
from tasks.guidance import (
    SPEED_PREVIEW_TIME,
    STEER_PREVIEW_TIME,
    preview_curvature,
    road_observation,
    sharpness_ahead,
    wrap_angle,
)
from tasks.interface import CONTROL_TIMESTEP, STATE_NAMES
from tasks.track import Batch, Track
from tasks.tyre import MagicFormula
from tasks.vehicles import Vehicle

STATE_FRENET = ("beta", "v", "rho", "s", "y_e", "psi_e")
STATE_WORLD = ("beta", "v", "rho", "psi", "x0", "y0")
ACTION = ("delta_f", "kappa")
MAX_CG_SHIFT = 0.5  # m: a perturbed or designed CG moves at most this far along the wheelbase (Stress, TuneConfig)
MAX_DRIVE_STATES = 1  # the drive's states at most (BicycleParams.drive_states): its last slip command
_G = 9.81
_STATIC_AXLE_LOAD = 650.0 * _G / 2  # N: what the default peaks are scaled by


def _axle(B, C, E):
    return field(default_factory=lambda: MagicFormula(B=B, C=C, D=_STATIC_AXLE_LOAD, E=E))


@dataclass(frozen=True)
class BicycleParams:
    """Single-track parameters (SI units); Magic Formula ``D`` is the axle's peak force in N.

    Defaults: the MuJoCo car's geometry and tyres summed per axle at static load
    (the paper's nominal car with this testbed's tyres); ``dhp.surrogate.identify`` fits them.
    """

    mass: float = 650.0  # kg
    l_f: float = 1.25  # m, CG to front axle
    l_b: float = 1.25  # m, CG to rear axle
    yaw_inertia: float | None = None  # kg m^2; None means m l_f l_b (Ackermann's lumped form)
    front: MagicFormula = _axle(14.0, 1.3, -1.0)  # F_Lf(alpha_f)
    rear: MagicFormula = _axle(21.0, 1.3, -1.0)  # F_Lb(alpha_b)
    drive: MagicFormula = _axle(12.0, 1.65, -0.5)  # F_D(kappa)
    drag: float = 0.4  # c_d, N s^2/m^2
    rolling: float = 0.012 * 650.0 * _G  # F_roll, N
    low_speed: float = 3.0  # m/s, v_low
    cg_height: float = 0.0  # m; > 0 adds longitudinal load transfer (0 is the paper's model)
    drive_give_speed: float = 0.0  # m/s; > 0: the tyres see kappa v / (v + this) (0 is the paper's model)
    drive_delay: float = 0.0  # s; > 0: each slip command reaches the tyres this far into its period (needs a servo)
    drive_steer: float = 0.0  # s; the drive steers the wheels by this x slip x yaw rate (0 is the paper's model)
    servo: Servo | None = None  # the steering path (dhp.surrogate.servo); None: the command is the angle (the paper's)

    RANGES = {  # allowed values of the scalar parameters (SI units)
        "mass": (50.0, 10000.0), "l_f": (0.1, 5.0), "l_b": (0.1, 5.0), "yaw_inertia": (1.0, 1e5),
        "drag": (0.0, 10.0), "rolling": (0.0, 5000.0), "low_speed": (0.1, 10.0), "cg_height": (0.0, 2.0),
        "drive_give_speed": (0.0, 50.0), "drive_delay": (0.0, 0.0199),
        "drive_steer": (-5.0, 5.0),
    }
    # what a file from before the fields were added gets
    OPTIONAL = {"drive_give_speed": 0.0, "drive_delay": 0.0, "drive_steer": 0.0}

    # What a file may give a tyre curve (D is the axle's peak force in N); MagicFormula itself
    # checks only the signs and C's range.
    CURVE_RANGES = {"B": (1e-3, 1e3), "C": (1e-3, 1.999), "D": (1.0, 1e6), "E": (-1e3, 1.0)}

    def __post_init__(self):
        if self.yaw_inertia is None:
            object.__setattr__(self, "yaw_inertia", self.mass * self.l_f * self.l_b)
        for name, (lo, hi) in self.RANGES.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value!r}")
        for name in ("front", "rear", "drive"):
            if not isinstance(getattr(self, name), MagicFormula):
                raise ValueError(f"{name} must be a MagicFormula, got {getattr(self, name)!r}")
        if self.servo is not None and not isinstance(self.servo, Servo):
            raise ValueError(f"servo must be a Servo or None, got {self.servo!r}")

    @property
    def wheelbase(self) -> float:
        return self.l_f + self.l_b

    @property
    def understeer_gradient(self) -> float:
        """``K_us = m/l (l_b/C_f - l_f/C_r)`` in rad s^2/m, from the linear cornering stiffnesses."""
        return self.mass / self.wheelbase * (self.l_b / self.front.stiffness - self.l_f / self.rear.stiffness)

    @property
    def drive_states(self) -> int:
        """The drive's states: its last slip command with a ``drive_delay``, else none (at most
        ``MAX_DRIVE_STATES``)."""
        return 1 if self.drive_delay > 0 else 0

    @property
    def r_width(self) -> int:
        """Components of DHP's ``R`` on this model: the task's seven, then the servo's states and the
        drive's."""
        return len(STATE_NAMES) + (0 if self.servo is None else self.servo.n_states) + self.drive_states

    def scaled(self, grip: float = 1.0, mass: float = 1.0, cg_shift: float = 0.0) -> BicycleParams:
        """This car with its tyres' grip scaled by ``grip``, its mass (with the yaw inertia and so the
        axle loads) by ``mass``, and its CG moved ``cg_shift`` m forward along the wheelbase (the load
        moves with it: the front axle carries ``(l_b + shift) / l_b`` of its load, the rear ``(l_f -
        shift) / l_f``; the yaw inertia stays, as the MuJoCo sweep's shifted chassis keeps its own):
        every axle's peak force ``D`` scales with its load and the grip, the curves' shapes stay (a
        perturbed car: ``dhp.evaluate.stress``; a design margin: ``TuneConfig.design_grip``)."""
        for name, value in (("grip", grip), ("mass", mass)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.1 <= value <= 5.0):
                raise ValueError(f"{name} scale must be in [0.1, 5.0], got {value!r}")
        reach = 0.5 * min(self.l_f, self.l_b)
        if not (isinstance(cg_shift, (int, float)) and math.isfinite(cg_shift) and abs(cg_shift) <= reach):
            raise ValueError(f"cg_shift must be in [{-reach:g}, {reach:g}] m (half the shorter of l_f and l_b), "
                             f"got {cg_shift!r}")
        front_load, rear_load = (self.l_b + cg_shift) / self.l_b, (self.l_f - cg_shift) / self.l_f

        def axle(curve, load):
            return replace(curve, D=curve.D * grip * mass * load)

        return replace(self, mass=self.mass * mass, yaw_inertia=self.yaw_inertia * mass, l_f=self.l_f - cg_shift,
                       l_b=self.l_b + cg_shift, front=axle(self.front, front_load), rear=axle(self.rear, rear_load),
                       drive=axle(self.drive, front_load))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["servo"] = None if self.servo is None else self.servo.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> BicycleParams:
        """Parameters from ``to_dict``'s output: every field present (a file that lacks one is
        refused, not filled with a nominal value), each a number in its range, the tyre
        curves objects of ``B, C, D, E``. ``servo`` may be absent or null: the paper's
        model, whose steering is the command (files from before the servo was identified);
        an absent ``OPTIONAL`` field is the paper's value (files from before it was added)."""
        d = io.mapping(d, "parameters")
        known = [f.name for f in fields(cls)]
        unknown = set(d) - set(known)
        if unknown:
            raise ValueError(f"unknown bicycle parameters {sorted(unknown)}; known: {sorted(known)}")
        missing = [name for name in known if name not in d and name != "servo" and name not in cls.OPTIONAL]
        if missing:
            raise ValueError(f"missing bicycle parameters {missing}")
        values = {}
        for name in known:
            if name == "servo":
                values[name] = None if d.get(name) is None else Servo.from_dict(d[name], "servo")
            elif name in cls.RANGES:
                values[name] = io.number(d.get(name, cls.OPTIONAL.get(name)), name, *cls.RANGES[name])
            else:
                curve = io.mapping(d[name], name)
                if set(curve) != {"B", "C", "D", "E"}:
                    raise ValueError(f"{name} must have exactly the keys B, C, D, E, got {sorted(curve)}")
                values[name] = MagicFormula(**{k: io.number(curve[k], f"{name}.{k}", *cls.CURVE_RANGES[k])
                                               for k in "BCDE"})
        return cls(**values)


def nominal_params(vehicle: Vehicle | str = "paper") -> BicycleParams:
    """The single-track model of a MuJoCo car (``tasks.vehicles``): its mass, axle positions and
    yaw inertia, and its tyres summed per axle at static load (drag and rolling resistance
    likewise). For the paper's car this is ``BicycleParams()`` exactly."""
    car = vehicles.vehicle(vehicle)
    if car == vehicles.PAPER:
        return BicycleParams()
    front, rear = car.axle_loads()
    ref = BicycleParams()
    return replace(ref, mass=car.mass, l_f=car.l_f, l_b=car.l_b, yaw_inertia=car.yaw_inertia,
                   front=replace(ref.front, D=front), rear=replace(ref.rear, D=rear), drive=replace(ref.drive, D=front),
                   drag=car.drag_coefficient, rolling=0.012 * car.mass * _G)


# -- continuous dynamics --------------------------------------------------------------


def _vehicle(p: BicycleParams, beta, v, rho, delta, kappa):
    """(beta_dot, v_dot, rho_dot) from Duals (or arrays, via the same code path)."""
    if p.drive_steer != 0:  # the drive steers the wheels in a turn (module docstring)
        delta = delta + kappa * rho * p.drive_steer
    sb, cb = dual.sin(beta), dual.cos(beta)
    ux = dual.floor_at(v * cb, p.low_speed)
    vs = v * sb
    alpha_f = delta - dual.arctan((vs + p.l_f * rho) / ux)
    alpha_b = -dual.arctan((vs - p.l_b * rho) / ux)
    f_lf = dual.apply(p.front, p.front.derivative, alpha_f)
    f_lb = dual.apply(p.rear, p.rear.derivative, alpha_b)
    if p.drive_give_speed > 0:  # the wheels' speed servo gives way (module docstring)
        v_low = dual.floor_at(v, p.low_speed)
        kappa = kappa * (v_low / (v_low + p.drive_give_speed))
    f_d = dual.apply(p.drive, p.drive.derivative, kappa)
    f_drag = p.drag * v * v + p.rolling * dual.tanh(v / 0.5)
    d_b = delta - beta
    cdb, sdb = dual.cos(d_b), dual.sin(d_b)

    def along_path(f_d):  # v_dot for a given drive force
        return (f_d * cdb - f_lf * sdb + f_lb * sb - f_drag) / p.mass

    if p.cg_height > 0:
        # Quasi-static longitudinal load transfer on the drive force, one fixed-point pass:
        # the front load moves by -m v_dot h / l and F_D at fixed slip scales with it. The
        # lateral forces are not scaled: the suspension's pitch mode delays the transfer
        # they feel (docs/NOTES.md).
        f_d = f_d * (1.0 - along_path(f_d) * (p.cg_height / (_G * p.l_b)))
    lateral = f_lf * cdb + f_lb * cb + f_d * sdb
    beta_dot = lateral / (p.mass * dual.floor_at(v, p.low_speed)) - rho
    v_dot = along_path(f_d)
    rho_dot = (p.l_f * dual.cos(delta) * f_lf - p.l_b * f_lb + p.l_f * dual.sin(delta) * f_d) / p.yaw_inertia
    return beta_dot, v_dot, rho_dot


def _as_duals(columns, jac):
    cols = np.column_stack(columns)
    return Dual.seeds(cols) if jac else list(cols.T)


def _stack(outputs, jac):
    if not jac:
        return np.stack(outputs, axis=1), None
    xdot = np.stack([o.val for o in outputs], axis=1)
    k = outputs[0].grad.shape[0]
    grads = np.empty((len(outputs), k, xdot.shape[0]))  # (6, K, N); a constant output's grad is 0.0
    for j, o in enumerate(outputs):
        grads[j] = o.grad
    return xdot, np.moveaxis(grads, 2, 0)  # (N, 6, K): [dxdot/dX | dxdot/du | dxdot/dextra]


BACKENDS = ("compiled", "numpy")  # the kernels (dhp.surrogate.kernels) or the dual-number reference below


def _check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return backend


def _contiguous(*arrays):
    return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)


def frenet_derivatives(p: BicycleParams, X, u, curvature, jac=False, backend: str = "compiled"):
    """``X_dot`` (N, 6) along a road of curvature ``k`` (N,); with ``jac`` also the
    Jacobian (N, 6, 9) w.r.t. ``[X, u, k]``."""
    if _check_backend(backend) == "compiled":
        X, u, k = _contiguous(X, u, np.reshape(curvature, -1))
        xdot, J = kernels.derivatives(kernels.pack(p), True, X, u, k, jac)
        return xdot, (J if jac else None)
    beta, v, rho, _s, y_e, psi_e, delta, kappa, curvature = _as_duals((X, u, curvature), jac)
    beta_dot, v_dot, rho_dot = _vehicle(p, beta, v, rho, delta, kappa)
    theta = beta + psi_e
    s_dot = v * dual.cos(theta) / (1.0 - curvature * y_e)
    outputs = (beta_dot, v_dot, rho_dot, s_dot, v * dual.sin(theta), rho - curvature * s_dot)
    return _stack(outputs, jac)


def body_accelerations(p: BicycleParams, X, u, backend: str = "compiled") -> np.ndarray:
    """``[v_dot, v (beta_dot + rho)]`` (N, 2), m/s²: the single-track body's acceleration along and
    across its path (positive to the left), as ``Physics.path_accelerations`` measures MuJoCo's, at
    states ``X`` (N, 6; its road coordinates do not enter) under ``u`` (N, 2: the wheel angle, the slip)."""
    xdot, _ = frenet_derivatives(p, X, u, np.zeros(len(X)), False, backend)
    return np.column_stack([xdot[:, 1], X[:, 1] * (xdot[:, 0] + X[:, 2])])


def world_derivatives(p: BicycleParams, X, u, jac=False, backend: str = "compiled"):
    """``X_dot`` (N, 6) for ``X = [beta, v, rho, psi, x0, y0]``; with ``jac`` also (N, 6, 8)."""
    if _check_backend(backend) == "compiled":
        X, u = _contiguous(X, u)
        xdot, J = kernels.derivatives(kernels.pack(p), False, X, u, np.zeros(len(X)), jac)
        return xdot, (J[:, :, :8] if jac else None)
    beta, v, rho, psi, _x, _y, delta, kappa = _as_duals((X, u), jac)
    beta_dot, v_dot, rho_dot = _vehicle(p, beta, v, rho, delta, kappa)
    heading = beta + psi
    outputs = (beta_dot, v_dot, rho_dot, rho, v * dual.cos(heading), v * dual.sin(heading))
    return _stack(outputs, jac)


def rk4(f, X, u, dt, jac=False, extra=None):
    """One RK4 step of ``X_dot = f(X, u, *extra)`` with ``u`` and ``extra`` held.

    ``extra`` is ``(values (N, E), tangent (N, E, 8))``: inputs fixed over the step
    (the road's curvature) and their derivatives w.r.t. ``[X, u]`` at the step's
    start. With ``jac``, ``f`` returns its Jacobian w.r.t. ``[x, u, extra]`` and this
    returns the exact ``dX_next/dX`` (N, 6, 6) and ``dX_next/du`` (N, 6, 2) of the
    discrete map, by propagating the tangent through the four stages.
    """
    n = X.shape[0]
    values, extra_tangent = extra if extra is not None else (np.zeros((n, 0)), np.zeros((n, 0, 8)))
    args = tuple(values.T)
    weights = (1.0, 2.0, 2.0, 1.0)
    offsets = (0.5, 0.5, 1.0)
    total = np.zeros_like(X)
    if jac:
        base = np.zeros((n, 8 + values.shape[1], 8))  # d[x_stage, u, extra]/d[X, u]
        base[:, 6:8, 6:8] = np.eye(2)
        base[:, 8:, :] = extra_tangent
        tangent = base.copy()
        tangent[:, :6, :6] = np.eye(6)
        d_total = np.zeros((n, 6, 8))
    x_stage = X
    for i, w in enumerate(weights):
        k, J = f(x_stage, u, *args, jac)
        total = total + w * k
        if jac:
            dk = J @ tangent  # (N, 6, 8)
            d_total += w * dk
        if i < 3:
            x_stage = X + offsets[i] * dt * k
            if jac:
                tangent = base.copy()
                tangent[:, :6, :] = offsets[i] * dt * dk
                tangent[:, :6, :6] += np.eye(6)
    X_next = X + (dt / 6.0) * total
    if not jac:
        return X_next
    d_next = (dt / 6.0) * d_total
    d_next[:, :, :6] += np.eye(6)
    return X_next, d_next[:, :, :6], d_next[:, :, 6:]


def _check_batch(X, u, width: int = 6):
    X = np.ascontiguousarray(X, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    if X.ndim != 2 or X.shape[1] != width:
        raise ValueError(f"state must have shape (N, {width}), got {X.shape}")
    if u.shape != (X.shape[0], 2):
        raise ValueError(f"action must have shape ({X.shape[0]}, 2) [delta_f, kappa], got {u.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(u))):
        raise ValueError("state and action must be finite (NaN or Inf found)")
    return X, u


def step_world(p: BicycleParams, X, u, dt: float = CONTROL_TIMESTEP, jac: bool = False, backend: str = "compiled"):
    """The plant alone: one control period for ``X = [beta, v, rho, psi, x0, y0]``."""
    X, u = _check_batch(X, u)
    if _check_backend(backend) == "compiled":
        n = len(X)
        X_next, dX, dU = kernels.step(kernels.pack(p), False, X, u, np.zeros(n), np.zeros((n, 8)), float(dt), jac)
        return (X_next, dX, dU) if jac else X_next
    return rk4(lambda x, a, j: world_derivatives(p, x, a, j, backend), X, u, dt, jac)


# -- along roads: the paper's augmented state -----------------------------------------


class Roads:
    """Roads for a batch of cars: car ``i`` drives ``tracks[index[i]]``."""

    def __init__(self, tracks: Sequence[Track], index: np.ndarray | None = None):
        self.tracks = list(tracks)
        if not self.tracks:
            raise ValueError("need at least one track")
        self.index = np.zeros(1, dtype=int) if index is None else np.asarray(index, dtype=int)
        if self.index.min() < 0 or self.index.max() >= len(self.tracks):
            raise ValueError(f"road index must be in [0, {len(self.tracks) - 1}], got {self.index}")
        self._group()

    def _group(self) -> None:
        self._batch = Batch(self.tracks, self.index)  # every car's road in one table (tasks.track.Batch)

    def assign(self, car: int, track: Track) -> None:
        """Car ``car`` drives ``track`` from now on (tracks no car drives any more are dropped)."""
        self.tracks.append(track)
        self.index[car] = len(self.tracks) - 1
        used = sorted(set(self.index.tolist()))
        self.tracks = [self.tracks[i] for i in used]
        self.index = np.searchsorted(used, self.index)
        self._group()

    @property
    def table(self) -> tuple:
        """Every car's road as the compiled queries take it (``tasks.track.Batch.table``)."""
        return self._batch.table

    def curvature(self, s):
        return self._batch.curvature_at(np.broadcast_to(s, self.index.shape))

    def heading(self, s):
        return self._batch.heading_at(np.broadcast_to(s, self.index.shape))

    def point(self, s):
        return self._batch.point_at(np.broadcast_to(s, self.index.shape))

    def preview_curvature(self, s, v, preview_time: float):
        """``k_ahead`` per car, exactly as the MuJoCo task computes it (``tasks.guidance``)."""
        s, v = np.broadcast_arrays(s, v)
        return preview_curvature(self._batch, s, v, preview_time)

    def sharpness_ahead(self, s, v, speed_preview_time: float):
        """``k_sharp`` per car (``tasks.guidance``)."""
        s, v = np.broadcast_arrays(s, v)
        return sharpness_ahead(self._batch, s, v, speed_preview_time)

    def mean_curvature_derivatives(self, s, ahead, compiled: bool = False):
        """(mean, d/ds, d/dahead), each (N,): see ``Track.mean_curvature_derivatives``;
        ``compiled``: the same from ``tasks.road_kernels``."""
        s, ahead = np.broadcast_arrays(s, ahead)
        if compiled:
            s, ahead = (np.ascontiguousarray(a, dtype=float) for a in (s, ahead))
            return road_kernels.mean_curvature_derivatives(self._batch.table, s, ahead)
        return self._batch.mean_curvature_derivatives(s, ahead)

    def observation(self, s, v, v_hat, preview_time: float, speed_preview_time: float):
        """The task's road observation (N, 5) per car, compiled (``tasks.guidance.road_observation``)."""
        return road_observation(self._batch, s, v, v_hat, preview_time, speed_preview_time)

    def length(self):
        return np.array([self.tracks[i].length for i in self.index])


# R = [beta, v, rho, y_e, psi_e, v_e, v_dot] from X = [beta, v, rho, s, y_e, psi_e]: the linear
# part of dR/dX (v_e moves with v; v_dot's row is the model's and is filled per step) and
# dX/dR for the coordinates R holds (s is the road's, not R's; v_e and v_dot are outputs). The
# index maps are the kernels' (dhp.surrogate.kernels), so the two backends share one definition.
_R_OF_X = np.zeros((7, 6))
_R_OF_X[np.arange(6), kernels.R_ROWS_OF_X] = 1.0
_X_OF_R = np.zeros((6, 7))
_X_OF_R[kernels.R_COORDINATES_OF_X, np.arange(5)] = 1.0


@dataclass(frozen=True)
class Transition:
    """One control period along roads for N cars (DHP's view of the plant); ``W`` is
    :attr:`Surrogate.width` and ``M`` :attr:`Surrogate.r_width` (6 and 7 without a servo)."""

    X: np.ndarray  # (N, W) Frenet state after the step
    R: np.ndarray  # (N, M) augmented state after the step
    dR_dR: np.ndarray | None  # (N, M, M) dR[t+1]/dR[t]
    dR_du: np.ndarray | None  # (N, M, 2) dR[t+1]/du[t]


_NO_JAC, _NO_U = np.zeros((0, 0, 0)), np.zeros((0, 0))  # what servo_compose is given in place of Jacobians


class Surrogate:
    """The bicycle model driving roads: ``R = [beta, v, rho, y_e, psi_e, v_e, v_dot]``.

    ``R`` omits the arc length ``s`` (the road is an exogenous input) and its
    ``v_e = v - v_hat`` and ``v_dot`` are outputs, not independent coordinates:
    ``dR[t+1]/dR[t]`` takes ``beta, v, rho, y_e, psi_e`` as the coordinates of the state
    (its columns for ``v_e`` and ``v_dot`` are zero). ``v_dot`` after a step is the
    model's ``v_dot`` at the new state under the held action, as MuJoCo's
    accelerometer reports it.

    With a steering servo (``params.servo``, :mod:`dhp.surrogate.servo`) the command goes
    through it: ``X`` gains the angle the last period applied (column ``APPLIED``, what
    ``v_dot`` is evaluated under) and the servo's states, and ``R`` gains the servo's states
    as coordinates after its seven (the task's ``R`` is ``R[:, :7]``): the wheel angle and
    the commands still waiting are state, and DHP's critic needs their ``lambda``.
    """

    def __init__(self, params: BicycleParams, roads: Roads, v_hat, preview_time: float = STEER_PREVIEW_TIME,
                 speed_preview_time: float = SPEED_PREVIEW_TIME, dt: float = CONTROL_TIMESTEP,
                 backend: str = "compiled"):
        self.params = params
        self.backend = _check_backend(backend)
        self.roads = roads
        self.v_hat = np.broadcast_to(np.asarray(v_hat, dtype=float), roads.index.shape).copy()
        self.preview_time = float(preview_time)
        self.speed_preview_time = float(speed_preview_time)
        self.dt = float(dt)
        self.servo = params.servo
        if self.servo is not None and abs(self.servo.dt - self.dt) > 1e-12:
            raise ValueError(f"the servo's control period ({self.servo.dt} s) must be the surrogate's ({self.dt} s)")
        if params.drive_delay > 0 and (self.servo is None or params.drive_delay >= self.dt):
            raise ValueError(f"a drive delay ({params.drive_delay} s) needs a steering servo (the surrogate's state "
                             f"beyond the body) and must be shorter than the control period ({self.dt} s)")
        self.drive_share = params.drive_delay / self.dt  # of a period, the last slip command still acting

    @property
    def width(self) -> int:
        """Columns of ``X``: 6, or with a servo 7 plus its states (and the drive's last slip command
        with a drive delay)."""
        return 6 if self.servo is None else APPLIED + 1 + self.servo.n_states + self.params.drive_states

    @property
    def r_width(self) -> int:
        """Columns of ``R``: 7, or with a servo 7 plus its states (``BicycleParams.r_width``)."""
        return self.params.r_width

    @property
    def memory_states(self) -> tuple[int, ...]:
        """``R``'s pure one-period memories of the action (``dhp.learn.train`` takes them as
        exogenous): a drive delay's last slip, ``R``'s last component."""
        return (self.r_width - 1,) if self.params.drive_states else ()

    @property
    def extra_state_names(self) -> tuple[str, ...]:
        """Names of ``R``'s states after the task's seven: the servo's, then the drive's."""
        steering = () if self.servo is None else self.servo.state_names
        return steering + (("drive_last_slip",) if self.params.drive_states else ())

    def _body_action(self, X, u):
        """The action the single-track body sees: ``u``, with a servo the applied angle instead of the command."""
        if self.servo is None:
            return u
        return np.column_stack([X[:, APPLIED], u[:, 1]])

    def assign(self, car: int, track: Track, v_hat: float) -> None:
        """Car ``car`` drives ``track`` at target speed ``v_hat`` from now on (a curriculum's next road)."""
        self.roads.assign(car, track)
        self.v_hat[car] = float(v_hat)

    def _road_over_step(self, X):
        """Curvature held over a step: the road's mean over the ``v dt`` metres ahead
        (its heading change over the step is then exact), with its tangent."""
        k, d_s, d_ahead = self.roads.mean_curvature_derivatives(X[:, 3], np.abs(X[:, 1]) * self.dt,
                                                                compiled=self.backend == "compiled")
        tangent = np.zeros((X.shape[0], 1, 8))
        tangent[:, 0, 3] = d_s
        tangent[:, 0, 1] = d_ahead * self.dt * np.sign(X[:, 1])
        return k[:, None], tangent

    def _f(self, X, u, k, jac):
        return frenet_derivatives(self.params, X, u, k, jac, self.backend)

    def start(self, s=0.0, y_e=0.0, psi_e=0.0, speed=None) -> np.ndarray:
        """States (N, :attr:`width`) on the roads' centrelines at ``v_hat`` (or ``speed``), a
        servo at rest straight ahead."""
        n = len(self.v_hat)
        X = np.zeros((n, self.width))
        X[:, 1] = self.v_hat if speed is None else speed
        X[:, 3], X[:, 4], X[:, 5] = s, y_e, psi_e
        return X

    def augmented(self, X, u_prev) -> np.ndarray:
        """``R`` (N, :attr:`r_width`) for states ``X`` with ``u_prev`` the action being held."""
        xdot, _ = self._f(X[:, :6], self._body_action(X, u_prev), self.roads.curvature(X[:, 3]), False)
        R = self._R(X, xdot[:, 1])
        return R if self.servo is None else np.column_stack([R, X[:, APPLIED + 1:]])

    def _R(self, X, v_dot) -> np.ndarray:
        return np.stack([X[:, 0], X[:, 1], X[:, 2], X[:, 4], wrap_angle(X[:, 5]), X[:, 1] - self.v_hat, v_dot],
                        axis=1)

    def road(self, X) -> np.ndarray:
        """``[rho_hat, psi_hat, v_hat, curvature, rho_ahead]`` (N, 5), as the MuJoCo task observes it
        (a function of ``s`` and ``v`` alone: DHP's next step takes the road of its last one,
        ``dhp.learn.train.train_loop``)."""
        s, v = X[:, 3], X[:, 1]
        if self.backend == "compiled":
            return self.roads.observation(s, v, self.v_hat, self.preview_time, self.speed_preview_time)
        k_ahead = self.roads.preview_curvature(s, v, self.preview_time)
        k_sharp = self.roads.sharpness_ahead(s, v, self.speed_preview_time)
        heading, curvature = self.roads.heading(s), self.roads.curvature(s)
        return np.stack([v * k_ahead, heading, self.v_hat, curvature, np.abs(v) * k_sharp], axis=1)

    def pose(self, X) -> np.ndarray:
        """``[x0, y0, psi]`` (N, 3) of the CG in the world."""
        psi_road = self.roads.heading(X[:, 3])
        p = self.roads.point(X[:, 3])
        normal = np.stack([-np.sin(psi_road), np.cos(psi_road)], axis=1)
        return np.column_stack([p + X[:, 4:5] * normal, psi_road + X[:, 5]])

    def observe(self, X, u_prev):
        """``(R, road)`` for cars ``X`` holding ``u_prev``: what the controller sees."""
        return self.augmented(X, u_prev), self.road(X)

    def lateral_acceleration(self, X, u) -> np.ndarray:
        """``v (beta_dot + rho)`` (N,), m/s^2, positive to the left (``u`` the action being held).
        The body's own: the road's curvature does not enter, so the rows may be any states of
        this surrogate's model (one car's history, say), not only one per car."""
        return body_accelerations(self.params, X[:, :6], self._body_action(X, u), self.backend)[:, 1]

    def frenet_step(self, X, u, jac: bool = False):
        """One control period of the single-track body in Frenet coordinates (``u[:, 0]`` its
        wheel angle; a servo is not stepped): ``X_next`` (N, 6), or with ``jac``
        ``(X_next, dX_next/dX (N, 6, 6), dX_next/du (N, 6, 2))`` (exact, see :func:`rk4`)."""
        X, u = _check_batch(X, u)
        k, k_tangent = self._road_over_step(X)
        if self.backend == "compiled":
            X_next, dX, dU = kernels.step(kernels.pack(self.params), True, X, u, k[:, 0], k_tangent[:, 0], self.dt, jac)
            return (X_next, dX, dU) if jac else X_next
        return rk4(self._f, X, u, self.dt, jac=jac, extra=(k, k_tangent))

    def step(self, X, u, jac: bool = False) -> Transition:
        """One control period in the paper's augmented state (DHP's view of the plant)."""
        X, u = _check_batch(X, u, self.width)
        if self.servo is not None:
            return self._step_with_servo(X, u, jac)
        return self._body_step(X, u, jac)

    def _step_with_servo(self, X, u, jac: bool) -> Transition:
        """The servo's period, then the body's under the angle it applied; the Jacobians by the
        chain rule through both (exact; joined per car in :func:`dhp.surrogate.servo.compose`)."""
        share = self.drive_share
        if self.backend == "compiled" and X.shape[0] < kernels.PARALLEL_BATCH:  # the three parts in one call
            X_next, R, dR_dR, dR_du = self.servo.step_along_roads(kernels.pack(self.params), self.roads.table, X, u,
                                                                  self.v_hat, self.dt, jac, share)
            return Transition(X_next, R, dR_dR, dR_du) if jac else Transition(X_next, R, None, None)
        stop = APPLIED + 1 + self.servo.n_states  # the steering's states end here; the drive's follow
        stepped = self.servo.step(X[:, APPLIED + 1:stop], u[:, 0], jac, body=X[:, :3])
        applied, after = stepped[0], stepped[1]
        body_X, body_u = np.ascontiguousarray(X[:, :6]), np.column_stack([applied, u[:, 1]])
        if share > 0:
            body, d_before = self._body_parts(body_X, body_u, jac, X[:, stop])
            drive = {"slip": u[:, 1], "d_before": d_before}
        else:
            body, drive = self._body_step(body_X, body_u, jac), {}
        if not jac:
            X_next, R, _, _ = servo_compose(body.X, body.R, _NO_JAC, _NO_JAC, applied, after, _NO_U, _NO_JAC, False,
                                            **drive)
            return Transition(X_next, R, None, None)
        X_next, R, dR_dR, dR_du = servo_compose(body.X, body.R, body.dR_dR, body.dR_du, applied, after,
                                                stepped[2], stepped[3], True, **drive)
        return Transition(X_next, R, dR_dR, dR_du)

    def _body_step(self, X, u, jac: bool) -> Transition:
        """:meth:`step` of the single-track body: ``X`` (N, 6), ``u[:, 0]`` the wheel angle."""
        return self._body_parts(X, u, jac)[0]

    def _body_parts(self, X, u, jac: bool, before=None):
        """:meth:`_body_step`, and with a drive delay (``before`` (N,): the slip command before
        ``u``'s) the period driven under the slip :func:`~dhp.surrogate.kernels.drive_slip` mixes,
        ``v_dot`` at its end under ``u``'s (the command's slip acting by then). Returns the
        transition (its ``dR'/du`` the command's) and ``dR'`` by ``before`` (N, 7), None without
        one (``kernels._augment_cars``)."""
        share = 0.0 if before is None else self.drive_share
        if self.backend == "compiled":  # the steps below, fused into one pass (kernels.transition)
            X_next, R, dR_dR, dR_du, d_before = kernels.transition(kernels.pack(self.params), self.roads.table, X, u,
                                                                   self.v_hat, self.dt, jac, share, before)
            step = Transition(X_next, R, dR_dR, dR_du) if jac else Transition(X_next, R, None, None)
            return step, (d_before if before is not None else None)
        driven = u
        if before is not None:
            slip = kernels.drive_slip(np.ascontiguousarray(u[:, 1]), np.ascontiguousarray(before), share)
            driven = np.column_stack([u[:, 0], slip])
        if not jac:
            X_next = self.frenet_step(X, driven)
            xdot, _ = self._f(X_next, u, self.roads.curvature(X_next[:, 3]), False)
            return Transition(X_next, self._R(X_next, xdot[:, 1]), None, None), None
        X_next, dX, dU = self.frenet_step(X, driven, jac=True)
        xdot, J = self._f(X_next, u, self.roads.curvature(X_next[:, 3]), True)  # v_dot row of R, under u
        H = np.broadcast_to(_R_OF_X, (X.shape[0], 7, 6)).copy()  # dR/dX_next
        H[:, 6, :] = J[:, 1, :6]
        dR_dR = H @ dX @ _X_OF_R
        dR_du = H @ dU  # through the step's state, by the action the body was driven under
        d_before = None
        if before is not None:
            d_before = share * dR_du[:, :, 1]
            dR_du[:, :, 1] *= 1.0 - share
        dR_du[:, 6, :] += J[:, 1, 6:8]
        return Transition(X_next, self._R(X_next, xdot[:, 1]), dR_dR, dR_du), d_before

    def finite_difference_jacobians(self, X, u, eps: float = 1e-6):
        """The paper's "perturbation through the plant model": central differences of
        ``R[t+1]`` with respect to the coordinates of ``R[t]`` and to ``u[t]``."""
        X, u = _check_batch(X, u, self.width)
        n, m = X.shape[0], self.r_width
        coords = {0: 0, 1: 1, 2: 2, 3: 4, 4: 5}  # R index -> X index
        coords.update({7 + j: APPLIED + 1 + j for j in range(m - 7)})  # the servo's states
        dR_dR = np.zeros((n, m, m))
        for r, c in coords.items():
            h = eps * max(1.0, float(np.max(np.abs(X[:, c]))))
            plus, minus = X.copy(), X.copy()
            plus[:, c] += h
            minus[:, c] -= h
            dR_dR[:, :, r] = (self.step(plus, u).R - self.step(minus, u).R) / (2 * h)
        dR_du = np.zeros((n, m, 2))
        for j in range(2):
            plus, minus = u.copy(), u.copy()
            plus[:, j] += eps
            minus[:, j] -= eps
            dR_du[:, :, j] = (self.step(X, plus).R - self.step(X, minus).R) / (2 * eps)
        return dR_dR, dR_du


def steady_turn(p: BicycleParams, rho: float, v: float) -> tuple[float, float, float]:
    """``(delta_f, kappa, beta)`` that hold yaw rate ``rho`` at speed ``v`` (the paper's
    pre-structuring experiment), solved on the model with ``scipy.optimize.least_squares``."""
    from scipy.optimize import least_squares

    def residual(z):
        beta, delta, kappa = z
        X = np.array([[beta, v, rho, 0.0, 0.0, 0.0]])
        xdot, _ = world_derivatives(p, X, np.array([[delta, kappa]]))
        return xdot[0, :3] * np.array([1.0, 1.0, 1.0])

    sol = least_squares(residual, x0=[0.0, p.wheelbase * rho / v, 0.01], xtol=1e-14, ftol=1e-14)
    if not sol.success or np.max(np.abs(sol.fun)) > 1e-9:
        raise ValueError(f"no steady turn at rho={rho} rad/s, v={v} m/s on this model ({sol.message})")
    beta, delta, kappa = sol.x
    return float(delta), float(kappa), float(beta)
