"""The steering path as the MuJoCo car has it: dead time, slew limit, servo lag (issue 18).

The MuJoCo car does not put the commanded angle on its wheels. Every 2 ms physics step
its steering target slews towards the command at ``STEER_RATE`` (``tasks.actuation``), and
the wheels follow the target through the position servo: a damped second-order system (the
knuckle's inertia against the actuator's kp and kv, ~80 rad/s, damping ~0.9), which lags a
ramp by about 22 ms and, behind slew-limited inputs, looks like a first-order lag of that time
(identified: ``dhp.surrogate.identify.fit_steering``; both orders are here). A perturbed car
may also hold each command back for a few control periods (a dead time). The paper's
single-track model takes the command as the wheel angle; identified on MuJoCo's data that
way, the fit inflates the yaw inertia by half to stand in for the lag, and the model's
one-step ``dR'/du`` comes out 42-46 % too large.

:class:`Servo` is that path as a discrete model per control period, with the servo's own
states. For a command ``u_t`` and dead time ``d`` periods the servo's input is
``c_t = u_{t-d}``; over the period's ``SUBSTEPS`` physics steps of ``h = dt / SUBSTEPS``::

    target <- target + clip(c_t - target, -STEER_RATE h, STEER_RATE h)
    angle  <- angle + (1 - exp(-h / time_constant)) (target - angle)          (first order)
    [angle, rate] <- Ad [angle, rate] + Bd target                              (second order)

(``Ad, Bd`` the exact discretisation of ``angle'' = w^2 (target - angle) - 2 zeta w angle'``,
``zeta = time_constant w / 2``) and the body sees the period's mean wheel angle (the trapezoid
over the sub-steps' ends), held over the period as the single-track model's ``delta_f``. Its
states are ``[target, angle, (rate,) u_{t-1}, ..., u_{t-d}]`` (the last ``d`` commands wait in a
register).

**Compliance** (:class:`Compliance`, optional): the chassis also pushes the wheels off the
servo's angle (the tyre forces act at the contact patch, below a steering axis that rolls and
pitches with the body; the wheels spin at ~100 rad/s as the body rolls). Identified from
MuJoCo, it is a linear deflection of the period's angle ``a`` by the body's state at the
period's start and by the same features lagged::

    f     = [beta, rho / v, a]
    wheel = a + c_now . f + c_lag . L
    L    <- decay L + (1 - decay) f

so the body sees ``wheel`` and ``L`` (three states) joins the servo's. Without it the fit
makes the yaw inertia 21-24 % too large to stand in for the deflection; with it, 6 %.

**The drive's delay** (``BicycleParams.drive_delay``, optional) is not the servo's but its state
sits after the servo's in a surrogate's ``X`` and ``R``: the last slip command, which the body
still sees for ``drive_delay`` of each period (``kernels.drive_slip``); :func:`compose` carries it
and its Jacobians.

Every map here is piecewise linear (the slew limit switches between the command and a
fixed step) or smooth (``rho / v``), so the Jacobians are exact away from the switching
points. Compiled (numba): identification drives thousands of periods per residual evaluation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from numba import njit
from scipy.linalg import expm

from dhp import io
from dhp.surrogate.kernels import PARALLEL_BATCH, on_threads, transition_serial
from tasks.interface import CONTROL_TIMESTEP, STEER_RATE

SUBSTEPS = 10  # physics steps per control period: the car's 2 ms timestep (mjcf/car.xml) in 20 ms
MAX_DEAD_TIME = 5  # control periods (100 ms: the sweep's range of steering delays)
COMPLIANCE_FEATURES = ("beta", "rho_over_v", "angle")  # f of the module docstring
COMPLIANCE_STATES = len(COMPLIANCE_FEATURES)  # L, the features lagged
MAX_STATES = 3 + MAX_DEAD_TIME + COMPLIANCE_STATES  # the widest steering path's states (second order)
MIN_FEATURE_SPEED = 1.0  # m/s: rho / v is taken at no less (the surrogate's cars drive forward)
BODY_COLUMNS = 3  # the body's state a step reads: beta, v, rho (R's first three coordinates)
APPLIED = 6  # the column of a surrogate's X holding the angle the last period applied (compose's layout)


@njit(cache=True)
def _period(follow, slew, c, target, angle, d):
    """One control period for one car: returns ``(applied, target, angle)`` and writes their
    derivatives with respect to ``(target, angle, c)`` at the period's start into ``d`` (3, 3)."""
    dt0, dt1, dt2 = 1.0, 0.0, 0.0  # d target / d(target0, angle0, c)
    da0, da1, da2 = 0.0, 1.0, 0.0  # d angle / ...
    s0, s1, s2 = 0.5 * da0, 0.5 * da1, 0.5 * da2
    total = 0.5 * angle
    for j in range(SUBSTEPS):
        gap = c - target
        if abs(gap) <= slew:  # reaches the command this step
            target = c
            dt0, dt1, dt2 = 0.0, 0.0, 1.0
        else:  # slews by a fixed step: its derivative carries over
            target += slew if gap > 0 else -slew
        angle += follow * (target - angle)
        da0 = (1.0 - follow) * da0 + follow * dt0
        da1 = (1.0 - follow) * da1 + follow * dt1
        da2 = (1.0 - follow) * da2 + follow * dt2
        w = 0.5 if j == SUBSTEPS - 1 else 1.0
        total += w * angle
        s0, s1, s2 = s0 + w * da0, s1 + w * da1, s2 + w * da2
    d[0, 0], d[0, 1], d[0, 2] = s0 / SUBSTEPS, s1 / SUBSTEPS, s2 / SUBSTEPS
    d[1, 0], d[1, 1], d[1, 2] = dt0, dt1, dt2
    d[2, 0], d[2, 1], d[2, 2] = da0, da1, da2
    return total / SUBSTEPS, target, angle


@njit(cache=True)
def _period2(sys, slew, c, target, angle, rate, d):
    """:func:`_period` for the second-order servo: ``[angle, rate] <- Ad [angle, rate] + Bd target``
    each physics step (``sys = [Ad00, Ad01, Ad10, Ad11, Bd0, Bd1]``, the exact discretisation).
    Returns ``(applied, target, angle, rate)`` and writes their derivatives with respect to
    ``(target, angle, rate, c)`` at the period's start into ``d`` (4, 4)."""
    a00, a01, a10, a11, b0, b1 = sys[0], sys[1], sys[2], sys[3], sys[4], sys[5]
    dt_ = np.array([1.0, 0.0, 0.0, 0.0])  # d target / d(target0, angle0, rate0, c)
    da = np.array([0.0, 1.0, 0.0, 0.0])  # d angle / ...
    dr = np.array([0.0, 0.0, 1.0, 0.0])  # d rate / ...
    s = 0.5 * da
    total = 0.5 * angle
    for j in range(SUBSTEPS):
        gap = c - target
        if abs(gap) <= slew:  # reaches the command this step
            target = c
            dt_[:] = 0.0
            dt_[3] = 1.0
        else:  # slews by a fixed step: its derivative carries over
            target += slew if gap > 0 else -slew
        angle, rate = a00 * angle + a01 * rate + b0 * target, a10 * angle + a11 * rate + b1 * target
        for k in range(4):
            da[k], dr[k] = a00 * da[k] + a01 * dr[k] + b0 * dt_[k], a10 * da[k] + a11 * dr[k] + b1 * dt_[k]
        w = 0.5 if j == SUBSTEPS - 1 else 1.0
        total += w * angle
        s += w * da
    for k in range(4):
        d[0, k], d[1, k], d[2, k], d[3, k] = s[k] / SUBSTEPS, dt_[k], da[k], dr[k]
    return total / SUBSTEPS, target, angle, rate


@njit(cache=True, nogil=True)
def _step_cars(follow, sys, slew, dead, comp, state, command, body, jac, lo, hi, applied, after, d_applied,
               d_after):
    """:meth:`Servo.step` for cars ``lo`` to ``hi``, into the outputs (the derivatives zeroed):
    first order (``follow``) or, with ``sys`` not empty, second order; ``comp`` is
    :meth:`Compliance.vector` or empty (none). Derivative columns: ``[state (m), command, beta, v,
    rho]``."""
    m = state.shape[1]
    second = sys.shape[0] > 0
    core = 3 if second else 2  # [target, angle(, rate)]; the waiting commands follow, then the compliance's lag
    mc = core + dead
    has = comp.shape[0] > 0
    width = m + 1 + BODY_COLUMNS
    d = np.zeros((4, 4))
    for i in range(lo, hi):
        c = command[i] if dead == 0 else state[i, mc - 1]
        c_col = m if dead == 0 else mc - 1  # where c comes from in [state, command]
        if second:
            a, after[i, 0], after[i, 1], after[i, 2] = _period2(sys, slew, c, state[i, 0], state[i, 1],
                                                                 state[i, 2], d)
        else:
            a, after[i, 0], after[i, 1] = _period(follow, slew, c, state[i, 0], state[i, 1], d)
        if dead > 0:
            after[i, core] = command[i]
            for r in range(core + 1, mc):
                after[i, r] = state[i, r - 1]
        if jac:
            for k in range(core + 1):  # the period's inputs: its own states, then c
                col = c_col if k == core else k
                for row in range(core + 1):  # applied, then the states after
                    if row == 0:
                        d_applied[i, col] += d[0, k]
                    else:
                        d_after[i, row - 1, col] += d[row, k]
            if dead > 0:
                d_after[i, core, m] = 1.0
                for r in range(core + 1, mc):
                    d_after[i, r, r - 1] = 1.0
        if not has:
            applied[i] = a
            continue
        v = body[i, 1]
        clamped = v < MIN_FEATURE_SPEED
        v = MIN_FEATURE_SPEED if clamped else v
        f0, f1, f2 = body[i, 0], body[i, 2] / v, a
        decay = comp[6]
        applied[i] = (a + comp[0] * f0 + comp[1] * f1 + comp[2] * f2 + comp[3] * state[i, mc]
                      + comp[4] * state[i, mc + 1] + comp[5] * state[i, mc + 2])
        after[i, mc] = decay * state[i, mc] + (1.0 - decay) * f0
        after[i, mc + 1] = decay * state[i, mc + 1] + (1.0 - decay) * f1
        after[i, mc + 2] = decay * state[i, mc + 2] + (1.0 - decay) * f2
        if jac:
            df1_dv = 0.0 if clamped else -body[i, 2] / (v * v)
            for col in range(width):  # d a: the servo's, so far in d_applied
                da = d_applied[i, col]
                d_applied[i, col] = (1.0 + comp[2]) * da
                d_after[i, mc + 2, col] = (1.0 - decay) * da
            for j in range(COMPLIANCE_STATES):
                d_applied[i, mc + j] += comp[3 + j]
                d_after[i, mc + j, mc + j] += decay
            d_applied[i, m + 1] += comp[0]
            d_applied[i, m + 2] += comp[1] * df1_dv
            d_applied[i, m + 3] += comp[1] / v
            d_after[i, mc, m + 1] += 1.0 - decay
            d_after[i, mc + 1, m + 2] += (1.0 - decay) * df1_dv
            d_after[i, mc + 1, m + 3] += (1.0 - decay) / v


@njit(cache=True)
def _step_outputs(state, jac):
    n, m = state.shape
    width = m + 1 + BODY_COLUMNS
    return (np.empty(n), np.empty((n, m)), np.zeros((n if jac else 0, width)),
            np.zeros((n if jac else 0, m, width)))


@njit(cache=True)
def _step_serial(follow, sys, slew, dead, comp, state, command, body, jac):
    applied, after, d_applied, d_after = _step_outputs(state, jac)
    _step_cars(follow, sys, slew, dead, comp, state, command, body, jac, 0, state.shape[0], applied, after,
               d_applied, d_after)
    return applied, after, d_applied, d_after


def _step(follow, sys, slew, dead, comp, state, command, body, jac):
    """:meth:`Servo.step` for N cars; split over threads from ``PARALLEL_BATCH`` cars (as the body's
    step: ``kernels.on_threads``)."""
    if state.shape[0] < PARALLEL_BATCH:
        return _step_serial(follow, sys, slew, dead, comp, state, command, body, jac)
    out = _step_outputs(state, jac)
    on_threads(state.shape[0], lambda lo, hi: _step_cars(follow, sys, slew, dead, comp, state, command, body, jac,
                                                         lo, hi, *out))
    return out


@njit(cache=True, nogil=True)
def _compose_cars(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after, jac, lo, hi, X, R, dR, du,
                  drive, slip, d_before):
    """:func:`compose` for cars ``lo`` to ``hi``, into its outputs (the derivatives zeroed).
    The servo's period and the body's joined (``Surrogate.step`` with a servo), per car:
    ``X = [body X, applied, servo state]``, ``R = [body R, servo state]`` and, by the chain rule
    through the applied angle, ``dR'/dR`` (N, M, M) and ``dR'/du`` (N, M, 2), ``M = 7 + n``.
    ``d_applied`` and ``d_after`` are :meth:`Servo.step`'s (columns: state, command, then the
    body's ``beta, v, rho``, which are ``R``'s first three). With a drive delay (``drive``) the
    period's slip command ``slip`` becomes the last state, and ``d_before`` (N, 7) is the body's
    ``dR'`` by the slip before it, the last state before the step (``kernels.transition``)."""
    n_s = after.shape[1]
    q = 7 + n_s  # the drive's state, if any
    for i in range(lo, hi):
        for j in range(6):
            X[i, j] = body_X[i, j]
        X[i, 6] = applied[i]
        for j in range(7):
            R[i, j] = body_R[i, j]
        for k in range(n_s):
            X[i, 7 + k] = after[i, k]
            R[i, 7 + k] = after[i, k]
        if drive:
            X[i, q], R[i, q] = slip[i], slip[i]
        if not jac:
            continue
        for r in range(7):
            g = body_du[i, r, 0]  # d(body R')/d(applied angle)
            for c in range(7):
                dR[i, r, c] = body_dR[i, r, c]
            for c in range(BODY_COLUMNS):
                dR[i, r, c] += g * d_applied[i, n_s + 1 + c]
            for k in range(n_s):
                dR[i, r, 7 + k] = g * d_applied[i, k]
            du[i, r, 0] = g * d_applied[i, n_s]
            du[i, r, 1] = body_du[i, r, 1]
            if drive:
                dR[i, r, q] = d_before[i, r]
        for k in range(n_s):
            for c in range(n_s):
                dR[i, 7 + k, 7 + c] = d_after[i, k, c]
            for c in range(BODY_COLUMNS):
                dR[i, 7 + k, c] = d_after[i, k, n_s + 1 + c]
            du[i, 7 + k, 0] = d_after[i, k, n_s]
        if drive:
            du[i, q, 1] = 1.0


@njit(cache=True)
def _compose_outputs(n, n_s, jac):
    m = 7 + n_s
    return np.empty((n, m)), np.empty((n, m)), np.zeros((n if jac else 0, m, m)), np.zeros((n if jac else 0, m, 2))


@njit(cache=True)
def _compose_serial(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after, jac, drive, slip, d_before):
    X, R, dR, du = _compose_outputs(body_X.shape[0], after.shape[1] + (1 if drive else 0), jac)
    _compose_cars(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after, jac, 0, body_X.shape[0],
                  X, R, dR, du, drive, slip, d_before)
    return X, R, dR, du


_NO_DRIVE = np.zeros((0, 7))


def compose(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after, jac, slip=None, d_before=None):
    """The servo's period and the body's joined (``Surrogate.step`` with a servo), per car:
    ``X = [body X, applied, servo state]``, ``R = [body R, servo state]`` and, by the chain rule
    through the applied angle, ``dR'/dR`` (N, M, M) and ``dR'/du`` (N, M, 2), ``M = 7 + n``
    (:func:`_compose_cars`; with a drive delay the slip commands ``slip`` (N,) are one more state,
    and ``d_before`` (N, 7) the body's ``dR'`` by the slip before); over every thread from
    ``PARALLEL_BATCH`` cars."""
    drive = slip is not None
    slip = np.ascontiguousarray(slip, dtype=float) if drive else np.zeros(0)
    d_before = _NO_DRIVE if d_before is None else np.ascontiguousarray(d_before, dtype=float)
    n = body_X.shape[0]
    if n < PARALLEL_BATCH:
        return _compose_serial(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after, jac, drive, slip,
                               d_before)
    out = _compose_outputs(n, after.shape[1] + (1 if drive else 0), jac)
    on_threads(n, lambda lo, hi: _compose_cars(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after,
                                               jac, lo, hi, *out, drive, slip, d_before))
    return out


@njit(cache=True)
def _step_along_roads(follow, sys, slew, dead, comp, p, road, X, u, v_hat, dt, jac, share):
    """:meth:`Servo.step_along_roads`: the servo's period, the body's (``transition_serial``) under
    the angle it applied (with a drive delay, ``share`` > 0, its slip mixed with ``X``'s last
    column: the slip before), and :func:`compose`, in one call (each part on the arrays it takes
    when called alone, so the same numbers)."""
    n = X.shape[0]
    drive = share > 0
    stop = X.shape[1] - (1 if drive else 0)  # the steering's states end here
    body = np.ascontiguousarray(X[:, :BODY_COLUMNS]) if comp.shape[0] > 0 else np.zeros((0, BODY_COLUMNS))
    applied, after, d_applied, d_after = _step_serial(follow, sys, slew, dead, comp,
                                                      np.ascontiguousarray(X[:, APPLIED + 1:stop]),
                                                      np.ascontiguousarray(u[:, 0]), body, jac)
    body_u = np.empty((n, 2))
    slip, before = np.empty(n if drive else 0), np.empty(n if drive else 0)
    for i in range(n):
        body_u[i, 0], body_u[i, 1] = applied[i], u[i, 1]
        if drive:
            slip[i], before[i] = u[i, 1], X[i, stop]
    X_next, R, dR_dR, dR_du, d_before = transition_serial(p, road, np.ascontiguousarray(X[:, :APPLIED]), body_u,
                                                          v_hat, dt, jac, share, before)
    return _compose_serial(X_next, R, dR_dR, dR_du, applied, after, d_applied, d_after, jac, drive, slip, d_before)


@njit(cache=True)
def _response(follow, sys, slew, dead, commands):
    """:meth:`Servo.response`: (angles, applied), each (R, T), every record from rest."""
    R, T = commands.shape
    angles, applied = np.empty((R, T)), np.empty((R, T))
    d = np.zeros((4, 4))
    second = sys.shape[0] > 0
    for i in range(R):
        target, angle, rate = 0.0, 0.0, 0.0
        for k in range(T):
            c = commands[i, k - dead] if k >= dead else 0.0
            if second:
                applied[i, k], target, angle, rate = _period2(sys, slew, c, target, angle, rate, d)
            else:
                applied[i, k], target, angle = _period(follow, slew, c, target, angle, d)
            angles[i, k] = angle
    return angles, applied


def compliance_features(body: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``f = [beta, rho / v, angle]`` (n, 3) for the body's ``[beta, v, rho]`` (n, 3) and the
    servo's angle (n,), ``rho / v`` taken at no less than ``MIN_FEATURE_SPEED`` (the compiled
    step's own, per car, is :func:`_step_cars`')."""
    body = np.asarray(body, dtype=float)
    v = np.maximum(body[:, 1], MIN_FEATURE_SPEED)
    return np.column_stack([body[:, 0], body[:, 2] / v, np.broadcast_to(angle, (len(body),))])


COEFFICIENT_RANGE = (-10.0, 10.0)  # a compliance coefficient (rad per rad, or rad per rad/m)
DECAY_RANGE = (0.0, 0.99)  # the lag's decay per control period


@dataclass(frozen=True)
class Compliance:
    """The wheels pushed off the servo's angle by the body (module docstring): ``now`` and
    ``lagged`` the coefficients of ``f = [beta, rho / v, angle]`` and of its lag ``L``,
    ``decay`` the lag's factor per control period (identified:
    ``dhp.surrogate.identify.fit_compliance``)."""

    now: tuple[float, float, float]
    lagged: tuple[float, float, float]
    decay: float

    def __post_init__(self):
        for name in ("now", "lagged"):
            values = getattr(self, name)
            lo, hi = COEFFICIENT_RANGE
            if not (isinstance(values, (tuple, list)) and len(values) == COMPLIANCE_STATES
                    and all(isinstance(c, (int, float)) and math.isfinite(c) and lo <= c <= hi for c in values)):
                raise ValueError(f"compliance {name} must be {COMPLIANCE_STATES} numbers in [{lo}, {hi}] (the "
                                 f"coefficients of {', '.join(COMPLIANCE_FEATURES)}), got {values!r}")
            object.__setattr__(self, name, tuple(float(c) for c in values))
        lo, hi = DECAY_RANGE
        if not (isinstance(self.decay, (int, float)) and math.isfinite(self.decay) and lo <= self.decay <= hi):
            raise ValueError(f"compliance decay must be in [{lo}, {hi}], got {self.decay!r}")

    def vector(self) -> np.ndarray:
        """``[now, lagged, decay]`` (7,), as the compiled step takes it."""
        return np.array([*self.now, *self.lagged, self.decay])

    def to_dict(self) -> dict:
        return {"now": list(self.now), "lagged": list(self.lagged), "decay": self.decay}

    @classmethod
    def from_dict(cls, d, name: str = "compliance") -> Compliance:
        d = io.mapping(d, name)
        if set(d) != {"now", "lagged", "decay"}:
            raise ValueError(f"{name} must have exactly the keys ['decay', 'lagged', 'now'], got {sorted(d)}")
        coefficients = {k: io.array(d[k], f"{name}.{k}", (COMPLIANCE_STATES,)) for k in ("now", "lagged")}
        return cls(**{k: tuple(v.tolist()) for k, v in coefficients.items()},
                   decay=io.number(d["decay"], f"{name}.decay", *DECAY_RANGE))


_NO_COMPLIANCE = np.zeros(0)


@dataclass(frozen=True)
class Servo:
    """The steering path between the command and the wheels (module docstring).

    ``time_constant``: the servo's lag behind a ramp, s (first order: its time constant);
    ``natural_frequency``: None for a first-order lag, or rad/s for a second-order servo (the
    knuckle's inertia against the position actuator: ``angle'' = w^2 (target - angle) - 2 zeta w
    angle'``, ``zeta = time_constant w / 2``, the same lag behind a ramp, slower at first);
    ``dead_time``: whole control periods a command waits (0-``MAX_DEAD_TIME``); ``slew_rate``:
    the target's rate limit, rad/s (the car's ``STEER_RATE``); ``dt``: the control period;
    ``compliance``: the body's deflection of the wheels (:class:`Compliance`) or None.
    """

    time_constant: float
    dead_time: int = 0
    slew_rate: float = STEER_RATE
    dt: float = CONTROL_TIMESTEP
    compliance: Compliance | None = None
    natural_frequency: float | None = None

    RANGES = {"time_constant": (1e-3, 0.5), "slew_rate": (1e-3, 100.0), "dt": (1e-3, 0.1)}
    FREQUENCY_RANGE = (5.0, 1000.0)  # rad/s

    def __post_init__(self):
        for name, (lo, hi) in self.RANGES.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"servo {name} must be in [{lo}, {hi}], got {value!r}")
        if not (isinstance(self.dead_time, int) and 0 <= self.dead_time <= MAX_DEAD_TIME):
            raise ValueError(f"servo dead_time must be an integer number of control periods in "
                             f"[0, {MAX_DEAD_TIME}], got {self.dead_time!r}")
        if self.compliance is not None and not isinstance(self.compliance, Compliance):
            raise ValueError(f"servo compliance must be a Compliance or None, got {self.compliance!r}")
        w, (lo, hi) = self.natural_frequency, self.FREQUENCY_RANGE
        if w is not None and not (isinstance(w, (int, float)) and math.isfinite(w) and lo <= w <= hi):
            raise ValueError(f"servo natural_frequency must be None (first order) or in [{lo}, {hi}] rad/s, "
                             f"got {w!r}")

    @property
    def order(self) -> int:
        return 1 if self.natural_frequency is None else 2

    @property
    def damping_ratio(self) -> float | None:
        """``zeta`` of a second-order servo (``time_constant = 2 zeta / w``); None for first order."""
        return None if self.natural_frequency is None else 0.5 * self.time_constant * self.natural_frequency

    @property
    def _core(self) -> int:
        """The servo's own states: ``[target, angle]``, and its ``rate`` with second order."""
        return 1 + self.order

    @property
    def n_states(self) -> int:
        """``[target, angle]`` (and ``rate``, second order), the ``dead_time`` commands waiting,
        and a compliance's lag."""
        return self._core + self.dead_time + (0 if self.compliance is None else COMPLIANCE_STATES)

    @property
    def state_names(self) -> tuple[str, ...]:
        lag = () if self.compliance is None else tuple(f"steer_lag_{f}" for f in COMPLIANCE_FEATURES)
        rate = ("steer_rate",) if self.order == 2 else ()
        return ("steer_target", "steer_angle", *rate, *(f"steer_waiting_{i + 1}" for i in range(self.dead_time)),
                *lag)

    @cached_property
    def _constants(self) -> tuple[float, np.ndarray, float]:
        """``(follow, sys, slew)`` per physics step: the first-order lag's share, the second
        order's exact discretisation ``[Ad00, Ad01, Ad10, Ad11, Bd0, Bd1]`` (empty for first
        order) and the slew limit's step."""
        h = self.dt / SUBSTEPS
        sys = np.zeros(0)
        if self.natural_frequency is not None:
            w, z = self.natural_frequency, self.damping_ratio
            M = np.zeros((3, 3))
            M[0, 1], M[1, 0], M[1, 1], M[1, 2] = 1.0, -w * w, -2.0 * z * w, w * w
            E = expm(M * h)
            sys = np.array([E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2]])
        return 1.0 - math.exp(-h / self.time_constant), sys, self.slew_rate * h

    @cached_property
    def _compliance_vector(self) -> np.ndarray:
        """The compliance as the compiled step takes it (empty: none), built once, not every step."""
        return _NO_COMPLIANCE if self.compliance is None else self.compliance.vector()

    def rest(self, n: int, angle: float | np.ndarray = 0.0, body: np.ndarray | None = None) -> np.ndarray:
        """States (n, ``n_states``) of a servo holding ``angle`` (every command so far was it);
        a compliance's lag holds its features at the body's ``[beta, v, rho]`` (n, 3) (default:
        driving straight)."""
        angle = np.broadcast_to(np.asarray(angle, dtype=float), (n,))
        state = np.repeat(angle[:, None], self._core + self.dead_time, axis=1)
        if self.order == 2:
            state[:, 2] = 0.0  # at rest: not moving
        if self.compliance is None:
            return state
        body = np.zeros((n, BODY_COLUMNS)) if body is None else np.broadcast_to(np.asarray(body, float), (n, 3))
        return np.column_stack([state, compliance_features(body, angle)])

    def _body(self, body, n: int) -> np.ndarray:
        if self.compliance is None:
            return np.zeros((0, BODY_COLUMNS))
        if body is None:
            raise ValueError("a servo with compliance needs the body's state [beta, v, rho] (N, 3) for its step")
        body = np.ascontiguousarray(body, dtype=float)
        if body.shape != (n, BODY_COLUMNS):
            raise ValueError(f"body must have shape ({n}, {BODY_COLUMNS}) (beta, v, rho), got {body.shape}")
        return body

    def step(self, state: np.ndarray, command: np.ndarray, jac: bool = False, body: np.ndarray | None = None):
        """One control period for N cars: ``state`` (N, ``n_states``), ``command`` (N,) the
        steering command, ``body`` (N, 3) the body's ``[beta, v, rho]`` at the period's start
        (needed with a compliance). Returns ``(applied (N,), next state)`` and with ``jac`` also
        the exact ``d applied / d[state, command, beta, v, rho]`` (N, n + 4) and
        ``d next / d[state, command, beta, v, rho]`` (N, n, n + 4)."""
        follow, sys, slew = self._constants
        state = np.ascontiguousarray(state, dtype=float)
        applied, after, d_applied, d_after = _step(follow, sys, slew, self.dead_time, self._compliance_vector, state,
                                                   np.ascontiguousarray(command, dtype=float),
                                                   self._body(body, len(state)), jac)
        return (applied, after, d_applied, d_after) if jac else (applied, after)

    def step_along_roads(self, packed, road_table, X: np.ndarray, u: np.ndarray, v_hat: np.ndarray, dt: float,
                         jac: bool, drive_share: float = 0.0):
        """A surrogate's whole period with this servo, compiled in one call for a batch below
        ``PARALLEL_BATCH`` cars: ``(X_next, R, dR'/dR, dR'/du)`` for ``X`` (N, 7 + n, and the drive's
        state last with ``drive_share`` > 0: :func:`compose`) and ``u``
        (N, 2), the body's parameters ``packed`` (``dhp.surrogate.kernels.pack``) on the road
        table ``road_table``. The numbers of :meth:`step`, ``kernels.transition`` and
        :func:`compose` called one after the other (``Surrogate.step``; tested)."""
        follow, sys, slew = self._constants
        return _step_along_roads(follow, sys, slew, self.dead_time, self._compliance_vector, packed, road_table,
                                 X, u, v_hat, float(dt), jac, float(drive_share))

    def drive(self, commands: np.ndarray, body: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Along a drive of ``commands`` (T,) from rest, with the body's measured ``[beta, v,
        rho]`` (T, 3) at each period's start (needed with a compliance): the angle the body sees
        in each period (T,) and the servo's states before each command acts (T, ``n_states``)."""
        commands = np.asarray(commands, dtype=float)
        if self.compliance is not None:
            body = self._body(body, len(commands))
        states, applied = np.empty((len(commands), self.n_states)), np.empty(len(commands))
        state = self.rest(1, body=None if body is None else body[:1])
        for t, c in enumerate(commands):
            states[t] = state[0]
            a, state = self.step(state, np.array([c]), body=None if self.compliance is None else body[t:t + 1])
            applied[t] = a[0]
        return applied, states

    def states(self, commands: np.ndarray, body: np.ndarray | None = None) -> np.ndarray:
        """The servo's states (T, ``n_states``) before each of the commands (T,) acts, from rest:
        what a surrogate carrying this servo would hold along a drive of those commands (with a
        compliance, along the body's measured ``[beta, v, rho]`` (T, 3))."""
        return self.drive(commands, body)[1]

    def response(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The servo's own wheel angle at the end of each period and the period's applied (mean)
        angle, each (R, T), for command sequences (R, T) driven from rest (no compliance:
        it needs the body, :meth:`drive`)."""
        follow, sys, slew = self._constants
        return _response(follow, sys, slew, self.dead_time,
                         np.ascontiguousarray(np.atleast_2d(commands), dtype=float))

    def without_compliance(self) -> Servo:
        return replace(self, compliance=None)

    def fit_dead_time(self, commands: np.ndarray, angles: np.ndarray) -> tuple[int, np.ndarray]:
        """The dead time (whole periods, 0-``MAX_DEAD_TIME``) at which this servo's response from
        rest to ``commands`` (T,) best fits the wheel ``angles`` (T,) measured at the end of each
        period (least squares; the compliance left out), and every candidate's rms error (rad)."""
        commands, angles = np.asarray(commands, dtype=float), np.asarray(angles, dtype=float)
        if commands.ndim != 1 or commands.shape != angles.shape or len(commands) < 2 * MAX_DEAD_TIME:
            raise ValueError(f"commands and angles must be two (T,) arrays with T >= {2 * MAX_DEAD_TIME}, got "
                             f"{commands.shape} and {angles.shape}")
        base = self.without_compliance()
        errors = np.array([np.sqrt(np.mean((replace(base, dead_time=d).response(commands)[0][0] - angles) ** 2))
                           for d in range(MAX_DEAD_TIME + 1)])
        return int(np.argmin(errors)), errors

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("time_constant", "dead_time", "slew_rate", "dt", "natural_frequency")}
        d["compliance"] = None if self.compliance is None else self.compliance.to_dict()
        return d

    @classmethod
    def from_dict(cls, d, name: str = "servo") -> Servo:
        """A servo from ``to_dict``'s output; ``compliance`` and ``natural_frequency`` may be
        absent (files from before them: none, first order)."""
        d = io.mapping(d, name)
        known, optional = {"time_constant", "dead_time", "slew_rate", "dt"}, {"compliance", "natural_frequency"}
        if not known <= set(d) <= known | optional:
            raise ValueError(f"{name} must have the keys {sorted(known)} and optionally {sorted(optional)}, "
                             f"got {sorted(d)}")
        dead = d["dead_time"]
        if not (isinstance(dead, int) and not isinstance(dead, bool)):
            raise ValueError(f"{name}.dead_time must be an integer number of control periods, got {dead!r}")
        comp = d.get("compliance")
        comp = None if comp is None else Compliance.from_dict(comp, f"{name}.compliance")
        w = d.get("natural_frequency")
        w = None if w is None else io.number(w, f"{name}.natural_frequency", *cls.FREQUENCY_RANGE)
        return cls(**{k: io.number(d[k], f"{name}.{k}", *cls.RANGES[k]) for k in cls.RANGES}, dead_time=dead,
                   compliance=comp, natural_frequency=w)


def identified_example() -> Servo:
    """The steering path the default identification gives the paper's car, rounded: a second-order
    servo (22.3 ms lag, 81.3 rad/s) with its compliance (README, Identification). A realistic servo
    where one is needed without identifying (``dhpcar warm``, ``benchmarks/surrogate.py``)."""
    return Servo(0.0223, natural_frequency=81.3, compliance=Compliance((0.0,) * 3, (-0.106, 0.449, -0.137), 0.8))
