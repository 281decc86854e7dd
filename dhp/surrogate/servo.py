"""The steering path as the MuJoCo car has it: dead time, slew limit, servo lag (issue 18).

The MuJoCo car does not put the commanded angle on its wheels. Every 2 ms physics step
its steering target slews towards the command at ``STEER_RATE`` (``tasks.actuation``), and
the wheels follow the target through the position servo, which behaves as a first-order
lag of about 24 ms (identified: ``dhp.surrogate.identify.fit_steering``). A perturbed car
may also hold each command back for a few control periods (a dead time). The paper's
single-track model takes the command as the wheel angle; identified on MuJoCo's data that
way, the fit inflates the yaw inertia by half to stand in for the lag, and the model's
one-step ``dR'/du`` comes out 42-46 % too large.

:class:`Servo` is that path as a discrete model per control period, with the servo's own
states. For a command ``u_t`` and dead time ``d`` periods the servo's input is
``c_t = u_{t-d}``; over the period's ``SUBSTEPS`` physics steps of ``h = dt / SUBSTEPS``::

    target <- target + clip(c_t - target, -STEER_RATE h, STEER_RATE h)
    angle  <- angle + (1 - exp(-h / time_constant)) (target - angle)

and the body sees the period's mean wheel angle (the trapezoid over the sub-steps' ends),
held over the period as the single-track model's ``delta_f``. Its states are
``[target, angle, u_{t-1}, ..., u_{t-d}]`` (the last ``d`` commands wait in a register).

Every map here is piecewise linear (the slew limit switches between the command and a
fixed step), so the Jacobians are exact away from the switching points. Compiled (numba):
identification drives thousands of periods per residual evaluation.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from dhp import io
from tasks.interface import CONTROL_TIMESTEP, STEER_RATE

SUBSTEPS = 10  # physics steps per control period: the car's 2 ms timestep (mjcf/car.xml) in 20 ms
MAX_DEAD_TIME = 5  # control periods (100 ms: the sweep's range of steering delays)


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
def _step(follow, slew, dead, state, command, jac):
    """:meth:`Servo.step` for N cars."""
    n, m = state.shape
    applied, after = np.empty(n), np.empty((n, m))
    d_applied = np.zeros((n if jac else 0, m + 1))
    d_after = np.zeros((n if jac else 0, m, m + 1))
    d = np.empty((3, 3))
    for i in range(n):
        c = command[i] if dead == 0 else state[i, 1 + dead]
        c_col = m if dead == 0 else 1 + dead  # where c comes from in [state, command]
        applied[i], after[i, 0], after[i, 1] = _period(follow, slew, c, state[i, 0], state[i, 1], d)
        if dead > 0:
            after[i, 2] = command[i]
            for r in range(3, m):
                after[i, r] = state[i, r - 1]
        if jac:
            for col, k in ((0, 0), (1, 1), (c_col, 2)):
                d_applied[i, col] += d[0, k]
                d_after[i, 0, col] += d[1, k]
                d_after[i, 1, col] += d[2, k]
            if dead > 0:
                d_after[i, 2, m] = 1.0
                for r in range(3, m):
                    d_after[i, r, r - 1] = 1.0
    return applied, after, d_applied, d_after


@njit(cache=True)
def compose(body_X, body_R, body_dR, body_du, applied, after, d_applied, d_after, jac):
    """The servo's period and the body's joined (``Surrogate.step`` with a servo), per car:
    ``X = [body X, applied, servo state]``, ``R = [body R, servo state]`` and, by the chain rule
    through the applied angle, ``dR'/dR`` (N, M, M) and ``dR'/du`` (N, M, 2), ``M = 7 + n``."""
    n, n_s = body_X.shape[0], after.shape[1]
    m = 7 + n_s
    X = np.empty((n, 7 + n_s))
    R = np.empty((n, m))
    dR = np.zeros((n if jac else 0, m, m))
    du = np.zeros((n if jac else 0, m, 2))
    for i in range(n):
        for j in range(6):
            X[i, j] = body_X[i, j]
        X[i, 6] = applied[i]
        for j in range(7):
            R[i, j] = body_R[i, j]
        for k in range(n_s):
            X[i, 7 + k] = after[i, k]
            R[i, 7 + k] = after[i, k]
        if not jac:
            continue
        for r in range(7):
            g = body_du[i, r, 0]  # d(body R')/d(applied angle)
            for c in range(7):
                dR[i, r, c] = body_dR[i, r, c]
            for k in range(n_s):
                dR[i, r, 7 + k] = g * d_applied[i, k]
            du[i, r, 0] = g * d_applied[i, n_s]
            du[i, r, 1] = body_du[i, r, 1]
        for k in range(n_s):
            for c in range(n_s):
                dR[i, 7 + k, 7 + c] = d_after[i, k, c]
            du[i, 7 + k, 0] = d_after[i, k, n_s]
    return X, R, dR, du


@njit(cache=True)
def _response(follow, slew, dead, commands):
    """:meth:`Servo.response`: (angles, applied), each (R, T), every record from rest."""
    R, T = commands.shape
    angles, applied = np.empty((R, T)), np.empty((R, T))
    d = np.empty((3, 3))
    for i in range(R):
        target, angle = 0.0, 0.0
        for k in range(T):
            c = commands[i, k - dead] if k >= dead else 0.0
            applied[i, k], target, angle = _period(follow, slew, c, target, angle, d)
            angles[i, k] = angle
    return angles, applied


@dataclass(frozen=True)
class Servo:
    """The steering path between the command and the wheels (module docstring).

    ``time_constant``: the servo's first-order lag, s; ``dead_time``: whole control periods a
    command waits (0-``MAX_DEAD_TIME``); ``slew_rate``: the target's rate limit, rad/s (the
    car's ``STEER_RATE``); ``dt``: the control period.
    """

    time_constant: float
    dead_time: int = 0
    slew_rate: float = STEER_RATE
    dt: float = CONTROL_TIMESTEP

    RANGES = {"time_constant": (1e-3, 0.5), "slew_rate": (1e-3, 100.0), "dt": (1e-3, 0.1)}

    def __post_init__(self):
        for name, (lo, hi) in self.RANGES.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"servo {name} must be in [{lo}, {hi}], got {value!r}")
        if not (isinstance(self.dead_time, int) and 0 <= self.dead_time <= MAX_DEAD_TIME):
            raise ValueError(f"servo dead_time must be an integer number of control periods in "
                             f"[0, {MAX_DEAD_TIME}], got {self.dead_time!r}")

    @property
    def n_states(self) -> int:
        """``[target, angle]`` and the ``dead_time`` commands waiting."""
        return 2 + self.dead_time

    @property
    def state_names(self) -> tuple[str, ...]:
        return ("steer_target", "steer_angle", *(f"steer_waiting_{i + 1}" for i in range(self.dead_time)))

    def _constants(self) -> tuple[float, float]:
        h = self.dt / SUBSTEPS
        return 1.0 - math.exp(-h / self.time_constant), self.slew_rate * h

    def rest(self, n: int, angle: float | np.ndarray = 0.0) -> np.ndarray:
        """States (n, ``n_states``) of a servo holding ``angle`` (every command so far was it)."""
        return np.broadcast_to(np.asarray(angle, dtype=float)[..., None], (n, self.n_states)).copy()

    def step(self, state: np.ndarray, command: np.ndarray, jac: bool = False):
        """One control period for N cars: ``state`` (N, ``n_states``), ``command`` (N,) the
        steering command. Returns ``(applied (N,), next state)`` and with ``jac`` also the
        exact ``d applied / d[state, command]`` (N, n + 1) and ``d next / d[state, command]``
        (N, n, n + 1)."""
        follow, slew = self._constants()
        state = np.ascontiguousarray(state, dtype=float)
        applied, after, d_applied, d_after = _step(follow, slew, self.dead_time, state,
                                                   np.ascontiguousarray(command, dtype=float), jac)
        return (applied, after, d_applied, d_after) if jac else (applied, after)

    def states(self, commands: np.ndarray) -> np.ndarray:
        """The servo's states (T, ``n_states``) before each of the commands (T,) acts, from rest:
        what a surrogate carrying this servo would hold along a drive of those commands."""
        commands = np.asarray(commands, dtype=float)
        out = np.empty((len(commands), self.n_states))
        state = self.rest(1)
        for t, c in enumerate(commands):
            out[t] = state[0]
            state = self.step(state, np.array([c]))[1]
        return out

    def response(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The wheels' angle at the end of each period and the period's applied (mean) angle,
        each (R, T), for command sequences (R, T) driven from rest."""
        follow, slew = self._constants()
        return _response(follow, slew, self.dead_time, np.ascontiguousarray(np.atleast_2d(commands), dtype=float))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d, name: str = "servo") -> Servo:
        d = io.mapping(d, name)
        known = {"time_constant", "dead_time", "slew_rate", "dt"}
        if set(d) != known:
            raise ValueError(f"{name} must have exactly the keys {sorted(known)}, got {sorted(d)}")
        dead = d["dead_time"]
        if not (isinstance(dead, int) and not isinstance(dead, bool)):
            raise ValueError(f"{name}.dead_time must be an integer number of control periods, got {dead!r}")
        return cls(**{k: io.number(d[k], f"{name}.{k}", *cls.RANGES[k]) for k in cls.RANGES}, dead_time=dead)
