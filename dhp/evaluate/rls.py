"""A local model of the plant learned online: recursive least squares on increments.

Incremental DHP (Zhou, van Kampen and Chu, for aircraft) does not trust a global model's
derivatives: it identifies, while flying, the linear map between *increments*::

    dR[t+1] - dR[t] ~ F (R[t] - R[t-1]) + G (u[t] - u[t-1])

over the state's coordinates, and takes ``F`` and ``G`` as ``dR'/dR`` and ``dR'/du``. Here it
is an option of online DHP in MuJoCo (``AdaptConfig.derivatives = "rls"``): the surrogate's
Jacobians at the first step are the prior, and every step's measured increment updates the
estimate (exponential forgetting). Only the rows and columns of R's measured coordinates
(``beta, v, rho, y_e, psi_e``; ``v_e``'s row is ``v``'s) and of the action are estimated; the
rest of the Jacobians (``v_dot``'s row, a servo's states) stays the surrogate's.

Guards: the regressor is scaled by typical magnitudes (angles beside speeds), an increment
too small to carry information is not used, the covariance is capped (no wind-up while the car
drives straight), and a non-finite or exploding estimate is refused and reported
(:attr:`RecursiveLeastSquares.failed`), after which the surrogate's Jacobians are used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COORDINATES = (0, 1, 2, 3, 4)  # beta, v, rho, y_e, psi_e: R's measured coordinates
V_E = 5  # R's v_e row
SCALE = np.array([0.01, 0.1, 0.01, 0.01, 0.005, 0.002, 0.01])  # typical per-step increments: coords, delta, kappa


@dataclass(frozen=True)
class RLSConfig:
    """Recursive least squares settings (one line each)."""

    forgetting: float = 0.995  # per step (a memory of about 200 steps, 4 s)
    prior_variance: float = 1.0  # the prior's weight: small trusts the surrogate longer (scaled units)
    max_variance: float = 1e3  # the covariance's trace cap (scaled units)
    min_excitation: float = 1e-3  # regressor norm (scaled units) below which a step is not used

    def __post_init__(self):
        if not 0.9 <= self.forgetting <= 1.0:
            raise ValueError(f"forgetting must be in [0.9, 1], got {self.forgetting}")
        for name in ("prior_variance", "max_variance", "min_excitation"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


class RecursiveLeastSquares:
    """``dR_coords[t+1] - dR_coords[t] = theta @ x`` with ``x`` the scaled increments of the
    coordinates and the action; ``theta`` starts from the surrogate's ``(F, G)``."""

    def __init__(self, dR_dR: np.ndarray, dR_du: np.ndarray, config: RLSConfig = RLSConfig()):
        c = list(COORDINATES)
        self.config = config
        self.theta = np.hstack([dR_dR[np.ix_(c, c)], dR_du[c]]) * SCALE  # in scaled regressor units
        self.P = np.eye(len(SCALE)) * config.prior_variance
        self.updates = 0
        self.failed: str | None = None

    def update(self, R_before: np.ndarray, R: np.ndarray, R_after: np.ndarray, u_before: np.ndarray,
               u: np.ndarray) -> None:
        """One measured increment: states ``R[t-1], R[t], R[t+1]`` and actions ``u[t-1], u[t]``."""
        if self.failed is not None:
            return
        c = list(COORDINATES)
        x = np.concatenate([R[c] - R_before[c], u - u_before]) / SCALE
        if np.linalg.norm(x) < self.config.min_excitation:
            return
        y = R_after[c] - R[c]
        cfg = self.config
        Px = self.P @ x
        gain = Px / (cfg.forgetting + x @ Px)
        theta = self.theta + np.outer(y - self.theta @ x, gain)
        P = (self.P - np.outer(gain, Px)) / cfg.forgetting
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(P))):
            self.failed = f"a non-finite estimate after {self.updates} updates"
            return
        trace = float(np.trace(P))
        if trace > cfg.max_variance:
            P *= cfg.max_variance / trace
        self.theta, self.P = theta, 0.5 * (P + P.T)
        self.updates += 1

    def jacobians(self, dR_dR: np.ndarray, dR_du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The surrogate's ``(dR'/dR, dR'/du)`` (N, M, M), (N, M, 2) with the estimated block put in
        (unchanged once the estimate has failed)."""
        if self.failed is not None:
            return dR_dR, dR_du
        c = list(COORDINATES)
        theta = self.theta / SCALE
        out_R, out_u = dR_dR.copy(), dR_du.copy()
        out_R[:, np.array(c)[:, None], np.array(c)[None, :]] = theta[:, :len(c)]
        out_u[:, c, :] = theta[:, len(c):]
        out_R[:, V_E, c], out_u[:, V_E] = theta[1, :len(c)], theta[1, len(c):]  # v_e = v - v_hat moves with v
        return out_R, out_u
