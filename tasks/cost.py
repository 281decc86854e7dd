"""The paper's primary costs U1 and U2 (values; ``dhp.learn.cost`` adds their gradients).

With the augmented state ``R = [beta, v, rho, y_e, psi_e, v_e, v_dot]``:

    U1 = y_e^2 + 13 psi_e^2 + v_e^2 / 20 + v_dot^2 / 20
    U2 = U1 + 5 (|rho v| - 4.5)^2   where |rho v| >= 4.5, else U1

with ``rho`` the road's target yaw rate: the paper's ``rho_hat``; the task passes
``rho_ahead`` (``tasks.guidance``: the road's sharpness over the speed preview), so
``rho * v`` is the lateral acceleration the road ahead asks for at the current
speed (m/s^2). Its magnitude treats left and right turns alike. Both are
vectorised over any leading batch shape of ``R`` (last axis 7).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

COSTS = ("U1", "U2")

# Weights on R (zero where U1 does not look).
U1_WEIGHTS = np.array([0.0, 0.0, 0.0, 1.0, 13.0, 1.0 / 20.0, 1.0 / 20.0])
LAT_ACC_LIMIT = 4.5  # m/s^2: above this U2 adds its penalty
LAT_ACC_WEIGHT = 5.0


def check_cost(name: str) -> str:
    if name not in COSTS:
        raise ValueError(f"cost must be one of {COSTS}, got {name!r}")
    return name


def lateral_excess(rho_hat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``max(|rho_hat v| - 4.5, 0)``, m/s^2."""
    return np.maximum(np.abs(rho_hat * v) - LAT_ACC_LIMIT, 0.0)


_U1_WEIGHTS = U1_WEIGHTS.tolist()


def primary_cost(name: str, R: np.ndarray, rho_hat: np.ndarray) -> np.ndarray:
    """U1 or U2 for states ``R`` (..., 7) and target yaw rates ``rho_hat`` (...). One state as
    a tuple of 7 floats (the task's case, every control step) takes plain Python and gives a
    float: the same sums, without numpy's cost per call (equal within 1e-12, tested)."""
    if isinstance(R, tuple) and isinstance(rho_hat, float):
        u = sum(w * r * r for w, r in zip(_U1_WEIGHTS, R))
        if check_cost(name) == "U2":
            u += LAT_ACC_WEIGHT * max(abs(rho_hat * R[1]) - LAT_ACC_LIMIT, 0.0) ** 2
        return u
    return cost_and_excess(name, R, rho_hat)[0]


def cost_and_excess(name: str, R: np.ndarray, rho_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`primary_cost` for arrays, with U2's :func:`lateral_excess` (``None`` for U1): what
    its gradient needs too (``dhp.learn.cost``)."""
    R = np.asarray(R, dtype=float)
    u = (R * R) @ U1_WEIGHTS
    if check_cost(name) == "U1":
        return u, None
    excess = lateral_excess(rho_hat, R[..., 1])
    return u + LAT_ACC_WEIGHT * excess ** 2, excess


def u2_steady_speed(curvature: float, v_hat: float) -> float:
    """The speed U2 itself prefers on a long turn of ``curvature`` with target ``v_hat``.

    In steady cornering (no tracking error, ``v_dot = 0``) U2 per step is
    ``(v_hat - v)^2 / 20 + 5 (v^2 |k| - 4.5)^2`` above the limit: its minimiser is
    ``v_hat`` where ``v_hat^2 |k| <= 4.5``, else the one root of the derivative between
    the limit speed ``sqrt(4.5 / |k|)`` and ``v_hat`` (the derivative rises there). So
    ``u2_steady_speed(k, v_hat)**2 * |k|`` is the sustained lateral acceleration an exact
    U2 optimiser holds in the middle of that turn: above 4.5 by construction of the cost.
    """
    k, v_hat = abs(float(curvature)), float(v_hat)
    if not (math.isfinite(k) and math.isfinite(v_hat) and v_hat > 0):
        raise ValueError(f"curvature must be finite and v_hat > 0 m/s, got {curvature}, {v_hat}")
    if v_hat * v_hat * k <= LAT_ACC_LIMIT:
        return v_hat
    return float(brentq(lambda v: _steady_u2_slope(v, k, v_hat)[0], math.sqrt(LAT_ACC_LIMIT / k), v_hat,
                        xtol=1e-10))


_W_V = float(U1_WEIGHTS[5])  # the speed error's weight, a Python float: numpy's scalar is slower to multiply


def _steady_u2_slope(v, k, v_hat):
    """d/dv of the steady U2 above its threshold (:func:`u2_steady_speed`), and its own derivative."""
    w_v = _W_V
    slope = -2.0 * w_v * (v_hat - v) + 4.0 * LAT_ACC_WEIGHT * k * v * (v * v * k - LAT_ACC_LIMIT)
    return slope, 2.0 * w_v + 4.0 * LAT_ACC_WEIGHT * k * (3.0 * v * v * k - LAT_ACC_LIMIT)


def u2_steady_speeds(curvature: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
    """:func:`u2_steady_speed` elementwise, for arrays (the ``"u2"`` speed law's reference, every
    control step): Newton from ``v_hat`` on the same derivative, which is convex and rising on
    ``[sqrt(4.5 / |k|), v_hat]``, so the iterates fall monotonically onto its root; ``v_hat``
    where the turn asks at most 4.5 m/s² at it. One element (a MuJoCo drive's step) goes through
    the same iteration on Python floats, equal to the bit and without numpy's per-call overhead
    (``benchmarks/speed_law.py``)."""
    k, v_hat = np.broadcast_arrays(np.abs(np.asarray(curvature, dtype=float)), np.asarray(v_hat, dtype=float))
    if k.size == 1:
        return np.full(k.shape, _u2_steady_speed_newton(float(k.flat[0]), float(v_hat.flat[0])))
    return _u2_steady_speeds_newton(k, v_hat)


def _u2_steady_speed_newton(k: float, v_hat: float) -> float:
    """:func:`_u2_steady_speeds_newton` for one ``|k|`` and ``v_hat``, on Python floats."""
    return _newton(k, v_hat, abs) if v_hat * v_hat * k > LAT_ACC_LIMIT else v_hat


def _u2_steady_speeds_newton(k: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
    """The Newton iteration of :func:`u2_steady_speeds` on arrays of ``|k|`` and ``v_hat`` (one shape)."""
    slows = v_hat * v_hat * k > LAT_ACC_LIMIT
    v = v_hat.copy()
    if slows.any():
        v[slows] = _newton(k[slows], v_hat[slows], lambda step: np.max(np.abs(step)))
    return v


def _newton(k, v_hat, largest):
    """Newton from ``v_hat`` on the steady U2's slope, for turns that slow the car (floats, or arrays of
    one shape), until the ``largest`` of its steps falls below 1e-12."""
    x = v_hat
    for _ in range(60):
        slope, curve = _steady_u2_slope(x, k, v_hat)
        step = slope / curve
        x = x - step
        if largest(step) < 1e-12:
            break
    return x


def limit_speed(k_sharp: np.ndarray, v_hat: np.ndarray, limit: float = LAT_ACC_LIMIT) -> np.ndarray:
    """``min(v_hat, sqrt(limit / |k_sharp|))``, elementwise: the fastest speed at most ``v_hat`` at
    which a turn of curvature ``k_sharp`` asks at most ``limit`` m/s² (U2's threshold by default),
    ``v_hat`` on a straight. The speed U2 keeps below its threshold and the scheduled LQR's speed
    law's reference; a little below U2's own optimum above it (:func:`u2_steady_speed`)."""
    k = np.abs(np.asarray(k_sharp, dtype=float))
    return np.minimum(v_hat, np.sqrt(limit / np.maximum(k, 1e-9)))


def reward_from_cost(cost: np.ndarray) -> np.ndarray:
    """dm_control-style reward in (0, 1]: ``1 / (1 + U)``, 1 at zero cost, monotone."""
    return 1.0 / (1.0 + np.asarray(cost, dtype=float))
