"""Linear-quadratic designs on the surrogate, the ground the scheduled LQR baseline and the LQR
pre-structuring of the TSK controller share.

* :func:`linearise`: the discrete lateral loop ``x = [beta, rho - v k, y_e, psi_e]`` with
  ``delta_f`` and the speed loop with ``kappa``, on a straight at one speed, from the
  surrogate's exact Jacobians (the body alone: a servo in the model is not in the design);
* :func:`riccati_gain`: the discrete LQR gain (``scipy.linalg.solve_discrete_are``);
* :func:`with_dead_time`: a loop whose input arrives ``d`` periods late, the commands in flight
  as states;
* :func:`static_gain`: the best feedback on chosen states alone (no commands in flight) through
  such a dead time: what the TSK steering rules' ``K0 + Ky y_e + Kpsi psi_e`` can hold;
* :func:`steering_gains`: that feedback on ``y_e`` and ``psi_e`` at each of several speeds.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov
from scipy.optimize import minimize

from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate, steady_turn
from tasks.track import Track

_LATERAL = [0, 2, 4, 5]  # beta, rho, y_e, psi_e in the Frenet state X
LATERAL_Q = np.diag([0.0, 0.0, 1.0, 13.0])  # U1's y_e^2 + 13 psi_e^2 on the lateral loop's state
STEER_WEIGHT = 20.0  # on delta_f^2, against LATERAL_Q
MAX_DEAD_TIME = 25  # control periods (0.5 s): the most a design goes through
STATIC_INPUTS = (2, 3)  # y_e and psi_e: what the TSK controller's steering consequents read


def linearise(params: BicycleParams, speed: float):
    """Discrete ``(A, B)`` of the lateral loop and ``(a, b)`` of the speed loop at ``speed``
    on a straight, from the surrogate's exact Jacobians (20 ms step)."""
    sur = Surrogate(params, Roads([Track.from_segments([(5000.0, 0.0)])]), v_hat=speed, preview_time=0.0)
    _, kappa0, _ = steady_turn(params, 0.0, speed)
    X = sur.start(s=100.0)[:, :6]  # the body alone: a servo (if the model has one) is not in the design
    u = np.array([[0.0, kappa0]])
    _, dX, dU = sur.frenet_step(X, u, jac=True)
    A = dX[0][np.ix_(_LATERAL, _LATERAL)]
    B = dU[0][_LATERAL, :1]
    return A, B, float(dX[0, 1, 1]), float(dU[0, 1, 1]), kappa0


def with_dead_time(A, B, Q, d: int):
    """The discrete ``(A, B, Q)`` of ``x' = A x + B u`` whose input arrives ``d`` periods late:
    the state ``[x, u_(k-d), ..., u_(k-1)]``, the new command entering at the end of the queue,
    no cost on the queue itself. ``d`` = 0 gives ``(A, B, Q)`` back."""
    if d == 0:
        return A, B, Q
    n, m = A.shape[0], B.shape[1]
    size = n + d * m
    A_d, B_d, Q_d = np.zeros((size, size)), np.zeros((size, m)), np.zeros((size, size))
    A_d[:n, :n], A_d[:n, n:n + m], Q_d[:n, :n] = A, B, Q
    A_d[n:size - m, n + m:] = np.eye((d - 1) * m)  # the queue moves one place per period
    B_d[size - m:] = np.eye(m)
    return A_d, B_d, Q_d


def static_gain(A, B, Q, S, d: int, start: np.ndarray, free=None) -> np.ndarray:
    """The static feedback ``u = -K x`` (no commands in flight among its inputs) with the least LQ
    cost ``sum x'Qx + u'Su`` of the loop through ``d`` periods of input dead time, from unit
    initial states of ``x`` (the queue empty): Nelder-Mead on the gains from ``start`` and its
    softer multiples, each cost a discrete Lyapunov solve; an unstable loop costs infinity.
    ``free``: the indices of ``x`` the feedback may read (default all; the others' gains 0)."""
    A_d, B_d, Q_d = with_dead_time(A, B, Q, d)
    n, size = A.shape[0], A_d.shape[0]
    free = np.arange(n) if free is None else np.asarray(free)
    X0 = np.zeros((size, size))
    X0[:n, :n] = np.eye(n)

    def full(k):
        out = np.zeros(n)
        out[free] = k
        return out

    def cost(k):
        K = np.concatenate([full(k), np.zeros(size - n)])[None]
        closed = A_d - B_d @ K
        if max(abs(np.linalg.eigvals(closed))) >= 1.0 - 1e-6:
            return np.inf
        return float(np.trace(solve_discrete_lyapunov(closed.T, Q_d + K.T @ S @ K) @ X0))

    starts = [start[free] * scale for scale in (1.0, 0.5, 0.2, 0.1, 0.05, 0.02)]
    runs = [minimize(cost, k, method="Nelder-Mead", options={"maxiter": 4000, "xatol": 1e-7, "fatol": 1e-10})
            for k in starts if np.isfinite(cost(k))]
    if not runs:
        raise ValueError(f"no stabilising static gain near the LQR's through {d} periods of dead time")
    return full(min(runs, key=lambda r: r.fun).x)


def riccati_gain(A, B, Q, S):
    """LQR gain ``K`` (u = -K x) and ``P`` of the discrete Riccati equation."""
    P = solve_discrete_are(A, B, Q, S)
    return np.linalg.solve(S + B.T @ P @ B, B.T @ P @ A), P


def lateral_gain(A, B, dead_time: int = 0, static: bool = False, steer_weight: float = STEER_WEIGHT) -> np.ndarray:
    """The lateral loop's gain row for U1's weights: the LQR's through ``dead_time`` periods (``4 +
    dead_time`` entries, the commands in flight last), or with ``static`` the best feedback on
    ``y_e`` and ``psi_e`` alone (4 entries, zero on beta and rho; :func:`static_gain`)."""
    S = np.array([[steer_weight]])
    K, _ = riccati_gain(*with_dead_time(A, B, LATERAL_Q, dead_time), S)
    if static:
        return static_gain(A, B, LATERAL_Q, S, dead_time, K[0, :4], free=STATIC_INPUTS)
    return K[0]


def steering_gains(params: BicycleParams, speeds, dead_time: int = 0,
                   steer_weight: float = STEER_WEIGHT) -> np.ndarray:
    """:func:`lateral_gain`'s static feedback at each speed: ``(len(speeds), 2)`` gains
    ``(k_y, k_psi)`` of ``delta_f = ... - k_y y_e - k_psi psi_e``."""
    check_dead_time(dead_time)
    return np.array([lateral_gain(*linearise(params, float(v))[:2], dead_time, True, steer_weight)[list(STATIC_INPUTS)]
                     for v in speeds])


def check_dead_time(dead_time) -> None:
    if not (isinstance(dead_time, (int, np.integer)) and 0 <= dead_time <= MAX_DEAD_TIME):
        raise ValueError(f"dead_time must be an integer number of control periods in [0, {MAX_DEAD_TIME}], "
                         f"got {dead_time!r}")
