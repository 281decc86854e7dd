"""What a controller's speed rules hold in steady driving, against U2's own optimum.

In a long turn of curvature ``k`` (0 on a straight) with target speed ``v_hat`` and no tracking
error, the speed consequents' output is ``kappa(v) = sum_i w_i(k v, v) (Kkap_i + Kv_i (v -
v_hat))`` (``v_dot = 0``; the speed rules fire on ``rho_ahead = v k``; with the ``"u2"`` speed law the error
is measured from U2's own steady speed in the turn instead, :meth:`TSKController.speed_reference`). The car
settles where that
equals the slip the surrogate needs to hold ``v`` in the turn (drag, rolling resistance and the
turn's own slip): :func:`steady_slip`, batched Newton on the surrogate's exact Jacobian. U2's own
steady optimum is ``tasks.cost.u2_steady_speed(k, v_hat)``: the target where the road asks at
most 4.5 m/s², slower above. :func:`steady_speed_error` is the difference, over a grid of the
envelope; :func:`fit_speed_biases` is the least-squares answer to "can the rule base hold it
at all": the 25 slip biases ``Kkap_i`` that make the speed law hold U2's optimum at every grid
point, the other gains kept (the speed law is linear in them at a given state). The fitted
controller is a diagnosis, not a tuning (DHP does not produce it); ``dhpcar speed-law`` prints
both and writes it.
"""

from __future__ import annotations

import numpy as np

from dhp.learn.fuzzy import TSKController
from dhp.surrogate.bicycle import BicycleParams, world_derivatives
from tasks.cost import LAT_ACC_LIMIT, u2_steady_speeds

RHO_HATS = np.linspace(0.0, 0.2, 21)  # rad/s, the road's asked yaw rate at the target speed
TARGET_SPEEDS = np.linspace(20.0, 40.0, 21)  # m/s: the paper's envelope
SEARCH = (-6.0, 3.0, 181)  # m/s below and above U2's optimum, points: where a steady speed is looked for
MIN_SLOPE = 1e-4  # slip per m/s: a flatter speed law than this is weighted as this (its error is large anyway)
SEARCH_LAT_ACC = 7.0  # m/s², the search's bound: 3 m/s above U2's optimum asks at most 6 on the grid


def steady_slip(params: BicycleParams, rho: np.ndarray, v: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """The slip command holding yaw rate ``rho`` at speed ``v`` in a steady turn, elementwise
    (``dhp.surrogate.bicycle.steady_turn``'s ``kappa``, batched): Newton on ``[beta, delta_f,
    kappa]`` with the model's exact Jacobian. Raises where a point does not converge (a turn
    beyond the tyres)."""
    rho, v = np.broadcast_arrays(np.asarray(rho, dtype=float), np.asarray(v, dtype=float))
    shape, rho, v = rho.shape, rho.ravel(), v.ravel()
    n = len(rho)
    z = np.column_stack([np.zeros(n), params.wheelbase * rho / v, np.full(n, 0.01)])  # steady_turn's start
    X, u = np.zeros((n, 6)), np.zeros((n, 2))
    X[:, 1], X[:, 2] = v, rho
    for _ in range(50):
        X[:, 0], u[:] = z[:, 0], z[:, 1:]
        xdot, J = world_derivatives(params, X, u, jac=True)
        F = xdot[:, :3]
        if np.max(np.abs(F)) < tol:
            return z[:, 2].reshape(shape)
        jac = J[:, :3][:, :, [0, 6, 7]]
        singular = ~(np.abs(np.linalg.det(jac)) > 1e-14)
        if singular.any():  # the tyres saturate: no Newton step (and no steady turn) from here
            break
        z = z - np.linalg.solve(jac, F[:, :, None])[:, :, 0]
    else:
        singular = np.zeros(n, dtype=bool)
    bad = np.argmax(singular) if singular.any() else np.argmax(np.max(np.abs(F), axis=1))
    raise ValueError(f"no steady turn at rho={rho[bad]:.4g} rad/s, v={v[bad]:.4g} m/s on this model "
                     f"(asks {rho[bad] * v[bad]:.3g} m/s²)")


def _grid(rho_hats, target_speeds):
    """The grid's points: curvature, target speed, U2's optimum, and whether U2 keeps the target."""
    rt, vt = np.meshgrid(np.asarray(rho_hats, float), np.asarray(target_speeds, float), indexing="ij")
    k = rt / vt
    v_opt = u2_steady_speeds(k, vt)
    return k, vt, v_opt, k * vt * vt <= LAT_ACC_LIMIT


def _speed_law(controller: TSKController, k, v_hat, v, biases=None):
    """The speed consequents' slip at speed ``v`` in a steady turn (elementwise)."""
    g = controller.gains
    biases = g[:, 3] if biases is None else biases
    w, _ = controller.antecedents(np.ravel(k * v), np.ravel(v))
    v_ref = controller.speed_reference(np.ravel(v_hat), np.ravel(k))  # the target, or U2's speed for the turn
    return (w @ biases + (w @ g[:, 4]) * (np.ravel(v) - v_ref)).reshape(np.shape(v))


def steady_speed_error(controller: TSKController, params: BicycleParams | None = None, rho_hats=RHO_HATS,
                       target_speeds=TARGET_SPEEDS, biases=None) -> dict:
    """Steady speed minus U2's optimum (m/s) over the grid ``rho_hats`` x ``target_speeds``
    (``error``, NaN where the speed law holds no steady speed within ``SEARCH`` of it; the
    nearest root otherwise), with the grid (``rho_hat``, ``v_hat``, ``v_u2``) and ``u2_keeps``
    (the road asks at most 4.5 m/s²: U2's optimum is the target). ``biases``: other slip biases
    to evaluate instead of the controller's (:func:`fit_speed_biases`)."""
    params = params or controller.surrogate_params()
    k, vt, v_opt, keeps = _grid(rho_hats, target_speeds)
    lo, hi, m = SEARCH
    offsets = np.linspace(lo, hi, m)
    v = v_opt[..., None] + offsets  # (R, V, m) candidate speeds
    kk, vv_hat = np.broadcast_to(k[..., None], v.shape), np.broadcast_to(vt[..., None], v.shape)
    feasible = kk * v * v <= SEARCH_LAT_ACC
    f = np.full(v.shape, np.nan)
    f[feasible] = _speed_law(controller, kk[feasible], vv_hat[feasible], v[feasible], biases) - steady_slip(
        params, kk[feasible] * v[feasible], v[feasible])
    cross = np.sign(f[..., :-1]) * np.sign(f[..., 1:]) < 0  # a sign change between neighbours: a root there
    error = np.full(k.shape, np.nan)
    for idx in zip(*np.nonzero(cross.any(axis=-1))):
        j = np.nonzero(cross[idx])[0]
        a, b = f[idx][j], f[idx][j + 1]
        roots = offsets[j] - a * (offsets[j + 1] - offsets[j]) / (b - a)  # linear between the neighbours
        error[idx] = roots[np.argmin(np.abs(roots))]
    return {"rho_hat": np.asarray(rho_hats, float), "v_hat": np.asarray(target_speeds, float), "v_u2": v_opt,
            "u2_keeps": keeps, "error": error}


def fit_speed_biases(controller: TSKController, params: BicycleParams | None = None, rho_hats=RHO_HATS,
                     target_speeds=TARGET_SPEEDS, ridge: float = 1e-3, iterations: int = 3) -> TSKController:
    """The controller with its slip biases ``Kkap_i`` refitted so that the speed law holds U2's
    steady optimum over the grid, every other gain its own. At each point the law's slip minus
    the needed slip, divided by its slope in ``v`` (what turns a slip residual into a speed
    error), is least-squared over the biases (the law is linear in them; the slopes are taken
    again from each iterate, ``iterations`` times), with a ridge ``ridge`` towards the
    controller's own biases: the rules that fire weakly on the grid keep theirs near it."""
    params = params or controller.surrogate_params()
    k, vt, v_opt, _ = _grid(rho_hats, target_speeds)
    k, vt, v_opt = k.ravel(), vt.ravel(), v_opt.ravel()
    w, _ = controller.antecedents(k * v_opt, v_opt)
    own = controller.gains[:, 3]
    needed = steady_slip(params, k * v_opt, v_opt)
    target = needed - (w @ controller.gains[:, 4]) * (v_opt - controller.speed_reference(vt, k))
    h = 0.05  # m/s, the slope's central difference
    up, down = v_opt + h, v_opt - h
    needed_slope = (steady_slip(params, k * up, up) - steady_slip(params, k * down, down)) / (2 * h)
    biases = own.copy()
    for _ in range(iterations):
        law_slope = (_speed_law(controller, k, vt, up, biases) - _speed_law(controller, k, vt, down, biases)) / (2 * h)
        slope = law_slope - needed_slope
        scale = 1.0 / np.maximum(np.abs(slope), MIN_SLOPE)  # slip residual -> speed error (m/s)
        A = scale[:, None] * w
        b = scale * target
        biases = np.linalg.solve(A.T @ A + ridge * len(b) * np.eye(len(own)), A.T @ b + ridge * len(b) * own)
    gains = controller.gains.copy()
    gains[:, 3] = biases
    metadata = dict(controller.metadata)
    metadata["speed_law_fit"] = {"ridge": ridge, "iterations": iterations,
                                 "rho_hats": [float(x) for x in np.ravel(rho_hats)],
                                 "target_speeds": [float(x) for x in np.ravel(target_speeds)]}
    return TSKController(gains, controller.antecedents, metadata)


def summary(result: dict) -> dict:
    """The figures a person reads: worst and rms |error| where U2 keeps the target, the worst
    where the road asks at most 4 m/s², the worst where U2 slows, points without a steady speed."""
    e, keeps = result["error"], result["u2_keeps"]
    rt, vt = np.meshgrid(result["rho_hat"], result["v_hat"], indexing="ij")
    gentle = rt * vt <= 4.0
    return {"worst_where_u2_keeps_target": float(np.nanmax(np.abs(e[keeps]))),
            "rms_where_u2_keeps_target": float(np.sqrt(np.nanmean(e[keeps] ** 2))),
            "worst_asking_up_to_4": float(np.nanmax(np.abs(e[gentle]))),
            "worst_where_u2_slows": float(np.nanmax(np.abs(e[~keeps]))) if (~keeps).any() else 0.0,
            "no_steady_speed": int(np.isnan(e).sum())}
