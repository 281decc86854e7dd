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
  design (``dhp.learn.lq.with_dead_time``), so each car's controller keeps its own commands; the robustness
  sweep's reference that knows each case's delay (``dhp.evaluate.sweep.DRIVERS``). With
  ``static``, the lateral gains are the best feedback on ``y_e`` and ``psi_e`` alone (through the
  dead time, if any; ``dhp.learn.lq.static_gain``): the structure of the TSK controller's steering rules
  (``K0 + Ky y_e + Kpsi psi_e``, scheduled in speed), no commands in flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dhp.learn.fuzzy import TSKController
from dhp.learn.lq import STEER_WEIGHT, check_dead_time, lateral_gain, linearise, riccati_gain
from dhp.learn.tune import initial_controller
from dhp.surrogate.bicycle import BicycleParams
from tasks.cost import LAT_ACC_LIMIT, limit_speed
from tasks.guidance import PREVIEW_DEFAULTS, sharpness_from
from tasks.interface import clip_action


def untuned(params: BicycleParams) -> TSKController:
    """The pre-structured, untrained TSK controller."""
    return initial_controller(params)


@dataclass
class ScheduledLQR:
    params: BicycleParams
    speeds: tuple[float, ...] = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
    steer_weight: float = STEER_WEIGHT  # on delta_f^2, against U1's y_e^2 + 13 psi_e^2
    slip_weight: float = 2.0  # on kappa^2, against U1's v_e^2 / 20
    lat_acc_limit: float = LAT_ACC_LIMIT
    dead_time: int = 0  # control periods of steering dead time the lateral design goes through
    static: bool = False  # the TSK controller's steering structure: feedback on y_e and psi_e alone (static_gain)

    def __post_init__(self):
        check_dead_time(self.dead_time)
        if not (np.isfinite(self.lat_acc_limit) and self.lat_acc_limit > 0):
            raise ValueError(f"lat_acc_limit must be a positive number of m/s^2, got {self.lat_acc_limit!r}")
        lat, lon, ff = [], [], []
        for v in self.speeds:
            A, B, a, b, kappa0 = linearise(self.params, v)
            lat.append(lateral_gain(A, B, self.dead_time, self.static, self.steer_weight))
            k_v, _ = riccati_gain(np.array([[a]]), np.array([[b]]), np.array([[1.0 / 20.0]]),
                                  np.array([[self.slip_weight]]))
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

    @property
    def _queued(self) -> bool:
        """Whether the lateral gains read commands in flight (a design through a dead time, not static)."""
        return self._lat.shape[1] > 4

    def _command(self, R: np.ndarray, road: np.ndarray):
        """The actions (N, 2), unclipped, and their steering's feedforward part (N,): the steady
        single-track steering of the road's curvature at the car's speed."""
        beta, v, rho, y_e, psi_e = R[:, 0], R[:, 1], R[:, 2], R[:, 3], R[:, 4]
        _, _, v_hat, k, rho_ahead = road.T
        lat, k_v, kappa0 = self.gains(v)
        x = np.column_stack([beta, rho - v * k, y_e, psi_e])
        if self._queued:
            x = np.column_stack([x, self._queue(R.shape[0])])
        feedforward = (self.params.wheelbase + self.k_us * v * v) * k
        delta = feedforward - np.sum(lat * x, axis=1)
        v_target = limit_speed(sharpness_from(rho_ahead, v), v_hat, self.lat_acc_limit)
        kappa = kappa0 - k_v * (v - v_target)
        return np.column_stack([delta, kappa]), feedforward

    def forward(self, R: np.ndarray, road: np.ndarray):
        return self._command(R, road)[0], None, None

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
        u, feedforward = self._command(R, road)
        u = clip_action(u)
        if self._queued:
            self._in_flight = np.column_stack([self._in_flight[:, 1:], u[:, 0] - feedforward])
        return u

    @property
    def previews(self) -> dict:
        """The task's default look-aheads (its speed law reads ``rho_ahead``)."""
        return dict(PREVIEW_DEFAULTS)

    def surrogate_params(self) -> BicycleParams:
        """The surrogate it was designed on."""
        return self.params
