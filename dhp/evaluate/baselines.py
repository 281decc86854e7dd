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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from dhp.learn.fuzzy import TSKController
from dhp.learn.tune import initial_controller
from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate, steady_turn
from tasks.cost import LAT_ACC_LIMIT
from tasks.guidance import PREVIEW_DEFAULTS
from tasks.interface import clip_action
from tasks.track import Track

_LATERAL = [0, 2, 4, 5]  # beta, rho, y_e, psi_e in the Frenet state X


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

    def __post_init__(self):
        Q = np.diag([0.0, 0.0, 1.0, 13.0])
        lat, lon, ff = [], [], []
        for v in self.speeds:
            A, B, a, b, kappa0 = linearise(self.params, v)
            K, _ = riccati_gain(A, B, Q, np.array([[self.steer_weight]]))
            k_v, _ = riccati_gain(np.array([[a]]), np.array([[b]]), np.array([[1.0 / 20.0]]),
                                  np.array([[self.slip_weight]]))
            lat.append(K[0])
            lon.append(k_v[0, 0])
            ff.append(kappa0)
        self._lat, self._lon, self._kappa0 = np.array(lat), np.array(lon), np.array(ff)
        self.k_us = self.params.understeer_gradient
        self.metadata = {"kind": "ScheduledLQR", "steer_weight": self.steer_weight, "slip_weight": self.slip_weight}

    def gains(self, v: np.ndarray):
        """Interpolated lateral gains (N, 4), speed gain (N,), drag-balancing slip (N,)."""
        v = np.clip(v, self.speeds[0], self.speeds[-1])
        lat = np.stack([np.interp(v, self.speeds, self._lat[:, j]) for j in range(4)], axis=1)
        return lat, np.interp(v, self.speeds, self._lon), np.interp(v, self.speeds, self._kappa0)

    def forward(self, R: np.ndarray, road: np.ndarray):
        beta, v, rho, y_e, psi_e = R[:, 0], R[:, 1], R[:, 2], R[:, 3], R[:, 4]
        _, _, v_hat, k, rho_ahead = road.T
        lat, k_v, kappa0 = self.gains(v)
        x = np.column_stack([beta, rho - v * k, y_e, psi_e])
        delta = (self.params.wheelbase + self.k_us * v * v) * k - np.sum(lat * x, axis=1)
        k_ahead = rho_ahead / np.maximum(v, 1.0)
        v_target = np.minimum(v_hat, np.sqrt(self.lat_acc_limit / np.maximum(k_ahead, 1e-9)))
        kappa = kappa0 - k_v * (v - v_target)
        return np.column_stack([delta, kappa]), None, None

    def act(self, observation: dict) -> np.ndarray:
        return self.forward(np.asarray(observation["state"])[None], np.asarray(observation["road"])[None])[0][0]

    def policy(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """Batched actions (N, 2) clipped to the task's action spec."""
        return clip_action(self.forward(R, road)[0])

    @property
    def previews(self) -> dict:
        """The task's default look-aheads (its speed law reads ``rho_ahead``)."""
        return dict(PREVIEW_DEFAULTS)

    def surrogate_params(self) -> BicycleParams:
        """The surrogate it was designed on."""
        return self.params
