"""Controllers to compare DHP with, driven by the same validation harness.

* :func:`untuned` - the paper's starting point: the pre-structured TSK controller
  (biases from the steady 0.1 rad/s turn, all gains zero).
* :class:`ScheduledLQR` - a gain-scheduled LQR designed on the (identified)
  surrogate: at each design speed the surrogate is linearised on a straight
  (its exact Jacobians), the lateral loop ``x = [beta, rho - v k, y_e, psi_e]`` with
  ``delta_f`` and the speed loop ``v`` with ``kappa`` get their discrete Riccati gains
  (``scipy.linalg.solve_discrete_are``) for U1's weights plus an input weight; gains
  are interpolated in speed. Feedforward: the steady single-track steering
  ``(l + K_us v^2) k`` and the slip that balances drag. Speed law: the target is
  ``min(v_hat, sqrt(4.5 / k_sharp))`` with ``k_sharp = rho_ahead / v`` the road's
  sharpness over the speed preview, so the comfort limit is respected by design.
  With ``dead_time`` = d > 0 control periods the lateral design goes through a steering
  dead time of d periods: the d commands in flight (their feedback parts) are states of the
  design (``with_dead_time``), so each car's controller keeps its own commands; the robustness
  sweep's reference that knows each case's delay (``dhp.evaluate.sweep.DRIVERS``). With
  ``static``, the lateral gains are the best feedback on ``y_e`` and ``psi_e`` alone (through the
  dead time, if any; ``static_gain``): the structure of the TSK controller's steering rules
  (``K0 + Ky y_e + Kpsi psi_e``, scheduled in speed), no commands in flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov
from scipy.optimize import minimize

from dhp.learn.fuzzy import TSKController
from dhp.learn.tune import initial_controller
from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate, steady_turn
from tasks.cost import LAT_ACC_LIMIT
from tasks.guidance import PREVIEW_DEFAULTS
from tasks.interface import clip_action
from tasks.track import Track

_LATERAL = [0, 2, 4, 5]  # beta, rho, y_e, psi_e in the Frenet state X
MAX_DEAD_TIME = 25  # control periods (0.5 s): the most a design goes through
STATIC_INPUTS = (2, 3)  # y_e and psi_e: what the TSK controller's steering consequents read (K0 + Ky y_e + Kpsi psi_e)


def untuned(params: BicycleParams) -> TSKController:
    """The pre-structured, untrained TSK controller."""
    return initial_controller(params)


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


@dataclass
class ScheduledLQR:
    params: BicycleParams
    speeds: tuple[float, ...] = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
    steer_weight: float = 20.0  # on delta_f^2, against U1's y_e^2 + 13 psi_e^2
    slip_weight: float = 2.0  # on kappa^2, against U1's v_e^2 / 20
    lat_acc_limit: float = LAT_ACC_LIMIT
    dead_time: int = 0  # control periods of steering dead time the lateral design goes through
    static: bool = False  # the TSK controller's steering structure: feedback on y_e and psi_e alone (static_gain)

    def __post_init__(self):
        if not (isinstance(self.dead_time, (int, np.integer)) and 0 <= self.dead_time <= MAX_DEAD_TIME):
            raise ValueError(f"dead_time must be an integer number of control periods in [0, {MAX_DEAD_TIME}], "
                             f"got {self.dead_time!r}")
        if not (np.isfinite(self.lat_acc_limit) and self.lat_acc_limit > 0):
            raise ValueError(f"lat_acc_limit must be a positive number of m/s^2, got {self.lat_acc_limit!r}")
        Q = np.diag([0.0, 0.0, 1.0, 13.0])
        lat, lon, ff = [], [], []
        for v in self.speeds:
            A, B, a, b, kappa0 = linearise(self.params, v)
            S = np.array([[self.steer_weight]])
            K, _ = riccati_gain(*with_dead_time(A, B, Q, self.dead_time), S)
            if self.static:
                K = static_gain(A, B, Q, S, self.dead_time, K[0, :4], free=STATIC_INPUTS)[None]
            k_v, _ = riccati_gain(np.array([[a]]), np.array([[b]]), np.array([[1.0 / 20.0]]),
                                  np.array([[self.slip_weight]]))
            lat.append(K[0])
            lon.append(k_v[0, 0])
            ff.append(kappa0)
        self._lat, self._lon, self._kappa0 = np.array(lat), np.array(lon), np.array(ff)
        self.k_us = self.params.understeer_gradient
        self.metadata = {"kind": "ScheduledLQR", "steer_weight": self.steer_weight, "slip_weight": self.slip_weight,
                         "lat_acc_limit": self.lat_acc_limit, "dead_time": self.dead_time, "static": self.static}
        self._in_flight = None  # with a dead time: each car's commands in flight, (N, dead_time)

    def gains(self, v: np.ndarray):
        """Interpolated lateral gains (N, 4 + dead_time), speed gain (N,), drag-balancing slip (N,)."""
        v = np.clip(v, self.speeds[0], self.speeds[-1])
        lat = np.stack([np.interp(v, self.speeds, self._lat[:, j]) for j in range(self._lat.shape[1])], axis=1)
        return lat, np.interp(v, self.speeds, self._lon), np.interp(v, self.speeds, self._kappa0)

    def _feedforward(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """The steady single-track steering of the road's curvature at the car's speed (N,)."""
        v = R[:, 1]
        return (self.params.wheelbase + self.k_us * v * v) * road[:, 3]

    def forward(self, R: np.ndarray, road: np.ndarray):
        beta, v, rho, y_e, psi_e = R[:, 0], R[:, 1], R[:, 2], R[:, 3], R[:, 4]
        _, _, v_hat, k, rho_ahead = road.T
        lat, k_v, kappa0 = self.gains(v)
        x = np.column_stack([beta, rho - v * k, y_e, psi_e])
        if self._lat.shape[1] > 4:  # through a dead time, with the commands in flight
            x = np.column_stack([x, self._queue(R.shape[0])])
        delta = self._feedforward(R, road) - np.sum(lat * x, axis=1)
        k_ahead = rho_ahead / np.maximum(v, 1.0)
        v_target = np.minimum(v_hat, np.sqrt(self.lat_acc_limit / np.maximum(k_ahead, 1e-9)))
        kappa = kappa0 - k_v * (v - v_target)
        return np.column_stack([delta, kappa]), None, None

    def _queue(self, cars: int) -> np.ndarray:
        if self._in_flight is None:
            self._in_flight = np.zeros((cars, self.dead_time))
        elif self._in_flight.shape[0] != cars:
            raise ValueError(f"this LQR (dead_time {self.dead_time}) keeps the commands in flight of "
                             f"{self._in_flight.shape[0]} cars and was called with {cars}: drive one copy per car "
                             "set (copy.deepcopy)")
        return self._in_flight

    def act(self, observation: dict) -> np.ndarray:
        return self.policy(np.asarray(observation["state"])[None], np.asarray(observation["road"])[None])[0]

    def policy(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """Batched actions (N, 2) clipped to the task's action spec. With a dead time, each call is
        one control step: the command's feedback part (after the clip) joins the car's queue."""
        u = clip_action(self.forward(R, road)[0])
        if self._lat.shape[1] > 4:
            self._in_flight = np.column_stack([self._in_flight[:, 1:], u[:, 0] - self._feedforward(R, road)])
        return u

    @property
    def previews(self) -> dict:
        """The task's default look-aheads (its speed law reads ``rho_ahead``)."""
        return dict(PREVIEW_DEFAULTS)

    def surrogate_params(self) -> BicycleParams:
        """The surrogate it was designed on."""
        return self.params
