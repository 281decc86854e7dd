"""A plain steering and speed law: the stand-in controller until DHP tunes one.

Steering: curvature feedforward ``l * curvature`` plus proportional feedback on
lateral and heading error. Speed: slip proportional to the error from a target
that respects the comfort limit, ``min(v_hat, sqrt(4.5 / k_sharp))`` with
``k_sharp = rho_ahead / v`` the road's sharpness over the speed preview.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SimpleLaw:
    wheelbase: float = 2.5  # m
    k_y: float = 0.02  # rad/m
    k_psi: float = 0.3  # rad/rad
    k_v: float = 0.03  # slip per m/s
    lat_acc_limit: float = 4.5  # m/s^2

    def act(self, observation: dict) -> np.ndarray:
        _, v, _, y_e, psi_e, _, _ = observation["state"]
        _, _, v_hat, curvature, rho_ahead = observation["road"]
        k_ahead = rho_ahead / max(v, 1.0)
        v_target = min(v_hat, np.sqrt(self.lat_acc_limit / max(k_ahead, 1e-9)))
        delta = self.wheelbase * curvature - self.k_y * y_e - self.k_psi * psi_e
        kappa = np.clip(self.k_v * (v_target - v), -0.2, 0.1)
        return np.array([delta, kappa])

    __call__ = act
