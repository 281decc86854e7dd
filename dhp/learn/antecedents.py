"""The 25 Gaussian antecedents shared by the TSK controller and the TSK critic (section 4).

Rule centres on the grid ``rho_hat_i in {-0.2, -0.1, 0, 0.1, 0.2}`` rad/s x
``v_i in {20, 25, 30, 35, 40}`` m/s (rule ``r = 5 iv + irho``)::

    m_i = exp(-(rho - rho_hat_i)^2 / (2 sigma_rho^2) - (v - v_i)^2 / (2 sigma_v^2))

normalised ``w_i = m_i / sum_j m_j``, with ``sigma_rho = 0.05`` rad/s and ``sigma_v = 2.5``
m/s by default (half the grid spacing; the paper does not give them).
"""

from __future__ import annotations

import math

import numpy as np

RHO_CENTRES = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])  # rad/s
V_CENTRES = np.array([20.0, 25.0, 30.0, 35.0, 40.0])  # m/s
SIGMA_RHO = 0.05  # rad/s
SIGMA_V = 2.5  # m/s
# Widths that keep the firing strengths finite and the rules distinct: a Gaussian far narrower
# than any input's resolution fires no rule at all (0/0), a far wider one fires all alike.
SIGMA_RANGES = {"sigma_rho": (1e-3, 1.0), "sigma_v": (0.05, 50.0)}  # rad/s, m/s
N_RULES = 25


class Antecedents:
    """The 25 normalised firing strengths and their derivative w.r.t. ``v``."""

    def __init__(self, sigma_rho: float = SIGMA_RHO, sigma_v: float = SIGMA_V):
        for name, value in (("sigma_rho", sigma_rho), ("sigma_v", sigma_v)):
            lo, hi = SIGMA_RANGES[name]
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
        self.sigma_rho, self.sigma_v = float(sigma_rho), float(sigma_v)
        rho, v = np.meshgrid(RHO_CENTRES, V_CENTRES, indexing="xy")  # rule r = 5 * iv + irho
        self.rho_c, self.v_c = rho.ravel(), v.ravel()

    def __call__(self, rho_hat: np.ndarray, v: np.ndarray):
        """``(w (N, 25), dw/dv (N, 25))``, ``rho_hat = v k`` moving with ``v``."""
        rho_hat = np.asarray(rho_hat, dtype=float)[:, None]
        v = np.asarray(v, dtype=float)[:, None]
        z_rho = (rho_hat - self.rho_c) / self.sigma_rho
        z_v = (v - self.v_c) / self.sigma_v
        log_m = -0.5 * (z_rho ** 2 + z_v ** 2)
        m = np.exp(log_m - log_m.max(axis=1, keepdims=True))  # scaled: w is unchanged, no underflow
        w = m / m.sum(axis=1, keepdims=True)
        k = np.divide(rho_hat, v, out=np.zeros_like(rho_hat), where=np.abs(v) > 1e-9)
        dlog_dv = -z_rho / self.sigma_rho * k - z_v / self.sigma_v
        dw_dv = w * (dlog_dv - np.sum(w * dlog_dv, axis=1, keepdims=True))
        return w, dw_dv
