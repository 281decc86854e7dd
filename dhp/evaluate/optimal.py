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

The best trajectory is driven once more as a full trace (``OptimalResult.trace`` and
its ``dhp.evaluate.metrics.road_metrics``): what the cost's optimum *does* (its sustained lateral
acceleration, its speed on the turns), not only what it costs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from dhp.evaluate.metrics import road_metrics
from dhp.evaluate.rollout import Trace, drive_surrogate
from dhp.learn.cost import PaperCost
from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate
from tasks.guidance import at_end
from tasks.interface import CONTROL_TIMESTEP, clip_action


@dataclass
class OptimalResult:
    cost: float  # J* (the best over the warm starts)
    warm_start_costs: dict  # name -> cost with du = 0
    optimised_costs: dict  # name -> cost after optimisation
    iterations: dict
    best: str  # the warm start whose optimised trajectory costs J*
    trace: Trace  # that trajectory, driven on the surrogate
    metrics: dict  # road_metrics of it (its "cost" is J*)


def _surrogate(params: BicycleParams, track, speed: float, previews: dict | None, cars: int) -> Surrogate:
    return Surrogate(params, Roads([track], np.zeros(cars, dtype=int)), speed, **(previews or {}))


def rollout_costs(params: BicycleParams, track, speed: float, policy, du: np.ndarray, previews: dict | None = None,
                  cost: str = "U2", max_steps: int | None = None) -> np.ndarray:
    """``J`` for each of ``du.shape[0]`` correction sequences (B, T, 2), driven as one batch;
    ``previews``: the surrogate's look-aheads (its defaults when ``None``)."""
    B, T, _ = du.shape
    sur = _surrogate(params, track, speed, previews, B)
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
        u = clip_action(policy(R, road) + du[:, min(k, T - 1)])
        X = sur.step(X, u).X
    return total


def _corrected(policy, du: np.ndarray):
    """``policy`` plus the correction ``du[k]`` (T, 2) at its k-th call, clipped as in
    ``rollout_costs`` (the last correction holds after ``T`` calls)."""
    calls = itertools.count()

    def forward(R, road):
        k = min(next(calls), len(du) - 1)
        return clip_action(policy(R, road) + du[k])

    return forward


def _expand(z: np.ndarray, knots: int, steps: int, per_knot: int) -> np.ndarray:
    """Piecewise-linear corrections (B, steps, 2) from knot values z (B, knots * 2)."""
    z = z.reshape(z.shape[0], knots, 2)
    t = np.arange(steps) / per_knot
    i = np.minimum(t.astype(int), knots - 2)
    w = (t - i)[None, :, None]
    return z[:, i] * (1 - w) + z[:, i + 1] * w


def optimal_cost(params: BicycleParams, track, speed: float, warm_starts: dict, previews: dict | None = None,
                 knot_time: float = 0.5, max_iter: int = 25, bound: tuple[float, float] = (0.05, 0.2)) -> OptimalResult:
    """J* on one road from each warm-start controller (``name -> policy(R, road) -> u``);
    corrections are piecewise linear between knots ``knot_time`` apart, at most ``max_iter``
    L-BFGS-B iterations per warm start."""
    if not CONTROL_TIMESTEP <= knot_time <= 10.0:
        raise ValueError(f"knot_time must be in [{CONTROL_TIMESTEP}, 10] s, got {knot_time}")
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    if not warm_starts:
        raise ValueError("optimal_cost needs at least one warm-start policy")
    steps = int(round(2.0 * track.length / speed / CONTROL_TIMESTEP))
    per_knot = int(round(knot_time / CONTROL_TIMESTEP))
    knots = steps // per_knot + 2
    n = knots * 2
    lo = np.tile([-bound[0], -bound[1]], knots)
    base, best, iters, corrections = {}, {}, {}, {}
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
        corrections[name] = sol.x if sol.fun < j0 else z0
    winner = min(best, key=best.get)
    du = _expand(corrections[winner][None], knots, steps, per_knot)[0]
    sur = _surrogate(params, track, speed, previews, 1)
    trace = drive_surrogate(sur, _corrected(warm_starts[winner], du), PaperCost("U2"),
                            max_time=steps * CONTROL_TIMESTEP)[0]
    return OptimalResult(best[winner], base, best, iters, winner, trace, road_metrics(trace, CONTROL_TIMESTEP))
