"""Primary costs with their analytic gradients, as DHP needs them.

The values are ``tasks.cost`` (the task reports the same numbers). Gradients with
``R`` components taken as independent coordinates (see ``dhp.learn.train``)::

    dU1/dR = 2 * U1_WEIGHTS * R
    dU2/dR = dU1/dR + [0, 20 e |rho|, 0, 0, 0, 0, 0],   e = max(|rho v| - 4.5, 0)

with ``rho = rho_ahead`` (the road's sharpness ahead, ``road[:, 4]``), because
``rho = v k`` moves with ``v`` (``d(rho v)/dv = 2 rho`` at a fixed previewed
curvature ``k``). Neither cost looks at ``u`` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.cost import LAT_ACC_WEIGHT, U1_WEIGHTS, check_cost, cost_and_excess
from tasks.guidance import RHO_AHEAD
from tasks.interface import STATE_NAMES

_TWICE_U1_WEIGHTS = 2.0 * U1_WEIGHTS


@dataclass(frozen=True)
class PaperCost:
    """U1 or U2: ``evaluate(R, u, road) -> (U, dU/dR, dU/du)`` for a batch."""

    name: str = "U2"

    def __post_init__(self):
        check_cost(self.name)

    def evaluate(self, R: np.ndarray, u: np.ndarray, road: np.ndarray):
        """``R`` (N, M >= 7): the task's seven components, then any the model adds (a servo's
        states), which the cost does not look at (their gradient is zero)."""
        rho = road[:, RHO_AHEAD]
        task = R[:, :len(STATE_NAMES)]
        value, excess = cost_and_excess(self.name, task, rho)
        grad = np.zeros_like(R)
        grad[:, :len(STATE_NAMES)] = _TWICE_U1_WEIGHTS * task
        if excess is not None:  # U2
            grad[:, 1] += 4.0 * LAT_ACC_WEIGHT * excess * np.abs(rho)
        return value, grad, np.zeros_like(u)


@dataclass(frozen=True)
class QuadraticCost:
    """``U = R^T Q R + u^T S u`` (the textbook check against the Riccati solution)."""

    Q: np.ndarray
    S: np.ndarray

    def evaluate(self, R: np.ndarray, u: np.ndarray, road: np.ndarray):
        value = np.einsum("ni,ij,nj->n", R, self.Q, R) + np.einsum("ni,ij,nj->n", u, self.S, u)
        return value, 2.0 * R @ self.Q, 2.0 * u @ self.S
