"""An optimal reference J* per road: trajectory optimisation on the surrogate.

Direct shooting of a correction to a closed-loop controller: the action is
``u(t) = pi(R(t)) + du(t)`` with ``du`` piecewise linear between knots every
``knot_time`` seconds (both channels), and the cost is the same as the
comparison's, ``J = sum_t U2(R_t) dt`` until the car reaches the end of the road.
``scipy.optimize.minimize`` (L-BFGS-B, bounded corrections) with the gradient by
central differences, all perturbed rollouts driven as one batch.

Why a correction to a controller rather than open-loop actions: with ``du = 0``
the cost is exactly that controller's, so the optimum can only be lower, and the
feedback keeps long horizons well conditioned. J* is the minimum over the warm
starts it is given (the controllers being compared): a lower bound on their costs
*on the surrogate* by construction. It is not a proof of global optimality.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from dhp.bicycle import BicycleParams, Roads, Surrogate
from dhp.cost import PaperCost
from dhp.train import ACTION_HIGH, ACTION_LOW
from tasks.driving import CONTROL_TIMESTEP
from tasks.guidance import at_end


@dataclass
class OptimalResult:
    cost: float  # J* (the best over the warm starts)
    warm_start_costs: dict  # name -> cost with du = 0
    optimised_costs: dict  # name -> cost after optimisation
    iterations: dict


def rollout_costs(params: BicycleParams, track, speed: float, policy, du: np.ndarray, previews: dict | None = None,
                  cost: str = "U2", max_steps: int | None = None) -> np.ndarray:
    """``J`` for each of ``du.shape[0]`` correction sequences (B, T, 2), driven as one batch;
    ``previews``: the surrogate's look-aheads (its defaults when ``None``)."""
    B, T, _ = du.shape
    sur = Surrogate(params, Roads([track], np.zeros(B, dtype=int)), speed, **(previews or {}))
    U = PaperCost(cost)
    X = sur.start()
    u = np.zeros((B, 2))
    length = track.length
    total = np.zeros(B)
    alive = np.ones(B, dtype=bool)
    for k in range(max_steps or T):
        R, road = sur.observe(X, u)
        total += np.where(alive, U.evaluate(R, u, road)[0], 0.0) * CONTROL_TIMESTEP
        alive &= ~at_end(X[:, 3], length)
        if not alive.any():
            break
        u = np.clip(policy(R, road) + du[:, min(k, T - 1)], ACTION_LOW, ACTION_HIGH)
        X = sur.step(X, u).X
    return total


def _expand(z: np.ndarray, knots: int, steps: int, per_knot: int) -> np.ndarray:
    """Piecewise-linear corrections (B, steps, 2) from knot values z (B, knots * 2)."""
    z = z.reshape(z.shape[0], knots, 2)
    t = np.arange(steps) / per_knot
    i = np.minimum(t.astype(int), knots - 2)
    w = (t - i)[None, :, None]
    return z[:, i] * (1 - w) + z[:, i + 1] * w


def optimal_cost(params: BicycleParams, track, speed: float, warm_starts: dict, previews: dict | None = None,
                 knot_time: float = 0.5, max_iter: int = 25, bound: tuple[float, float] = (0.05, 0.2)) -> OptimalResult:
    """J* on one road from each warm-start controller (``name -> policy(R, road) -> u``)."""
    steps = int(round(2.0 * track.length / speed / CONTROL_TIMESTEP))
    per_knot = int(round(knot_time / CONTROL_TIMESTEP))
    knots = steps // per_knot + 2
    n = knots * 2
    lo = np.tile([-bound[0], -bound[1]], knots)
    base, best, iters = {}, {}, {}
    eps = 1e-4
    for name, policy in warm_starts.items():
        def f_and_grad(z, policy=policy):
            Z = np.vstack([z, z + eps * np.eye(n), z - eps * np.eye(n)])
            costs = rollout_costs(params, track, speed, policy, _expand(Z, knots, steps, per_knot), previews,
                                  max_steps=steps)
            return costs[0], (costs[1:n + 1] - costs[n + 1:]) / (2 * eps)

        z0 = np.zeros(n)
        j0, _ = f_and_grad(z0)
        sol = minimize(f_and_grad, z0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, -lo)),
                       options={"maxiter": max_iter})
        base[name], best[name], iters[name] = float(j0), float(min(sol.fun, j0)), int(sol.nit)
    return OptimalResult(min(best.values()), base, best, iters)
