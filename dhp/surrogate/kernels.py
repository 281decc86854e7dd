"""The single-track model and its exact Jacobians, compiled (numba): the surrogate's hot path.

:mod:`dhp.surrogate.bicycle` writes the model once with forward-mode dual numbers over
numpy arrays (:mod:`dhp.surrogate.dual`); that is the reference, and it costs about fifty
numpy calls per RK4 stage whatever the batch, so a small batch runs at a few thousand
car-steps per second. These kernels are the same arithmetic per car in compiled loops:

* the vehicle part (sideslip, speed and yaw-rate equations) with a dual number as a
  6-tuple ``(value, d/dbeta, d/dv, d/drho, d/ddelta, d/dkappa)``: tuples live in registers,
  so the chain rule costs no allocation;
* the kinematics (Frenet or world) with their partial derivatives written out;
* classical RK4 over the control period with the tangent propagated through the four
  stages exactly as :func:`dhp.surrogate.bicycle.rk4` does;
* DHP's whole step along roads in one pass (:func:`transition`: the road's queries from
  :mod:`tasks.road_kernels`, the step, the augmented state and its Jacobians) and
  identification's open-loop drives (:func:`simulate`).

``tests/test_kernels.py`` holds them equal to the reference within 1e-9 (values and
Jacobians, both kinematics, with and without load transfer, at low speed and on a
curvature step). Compiled on first use (about 8 s on the 2-core machine) and cached on disk
by numba (``cache=True``). The helpers are separate compiled functions that LLVM inlines:
numba's own IR inlining (``inline="always"``) made the first compile three times longer and
the kernels no faster.
"""

from __future__ import annotations

import math
import os
from functools import lru_cache

import numpy as np
from numba import get_num_threads, njit

from tasks.road_kernels import curvature_at, mean_curvature_derivative_at

# Parameter vector layout (pack): scalars, then B C D E of the front, rear and drive curves.
MASS, L_F, L_B, INERTIA, DRAG, ROLLING, LOW_SPEED, CG_HEIGHT, FRONT, REAR, DRIVE = 0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16
DRIVE_GIVE, DRIVE_STEER = 20, 21
N_PARAMS = 22
_G = 9.81


@lru_cache(maxsize=64)
def pack(p) -> np.ndarray:
    """``BicycleParams`` as the kernels' float vector (cached: parameters are frozen)."""
    out = np.empty(N_PARAMS)
    out[:8] = (p.mass, p.l_f, p.l_b, p.yaw_inertia, p.drag, p.rolling, p.low_speed, p.cg_height)
    for start, curve in ((FRONT, p.front), (REAR, p.rear), (DRIVE, p.drive)):
        out[start:start + 4] = (curve.B, curve.C, curve.D, curve.E)
    out[DRIVE_GIVE] = p.drive_give_speed
    out[DRIVE_STEER] = p.drive_steer
    out.flags.writeable = False
    return out


# -- dual numbers as 6-tuples ---------------------------------------------------------------


@njit(cache=True)
def _lin(a, ca, b, cb, val):
    """A dual of value ``val`` whose gradient is ``ca grad(a) + cb grad(b)``."""
    return (val, ca * a[1] + cb * b[1], ca * a[2] + cb * b[2], ca * a[3] + cb * b[3], ca * a[4] + cb * b[4],
            ca * a[5] + cb * b[5])


@njit(cache=True)
def _chain(a, val, slope):
    """``f(a)`` for a scalar ``f`` with ``f(a) = val`` and ``f'(a) = slope``."""
    return (val, slope * a[1], slope * a[2], slope * a[3], slope * a[4], slope * a[5])


@njit(cache=True)
def _seed(val, i):
    """Seed variable ``i`` of the five (beta, v, rho, delta, kappa) at ``val``."""
    return (val, 1.0 if i == 0 else 0.0, 1.0 if i == 1 else 0.0, 1.0 if i == 2 else 0.0, 1.0 if i == 3 else 0.0,
            1.0 if i == 4 else 0.0)


@njit(cache=True)
def _add(a, b):
    return _lin(a, 1.0, b, 1.0, a[0] + b[0])


@njit(cache=True)
def _sub(a, b):
    return _lin(a, 1.0, b, -1.0, a[0] - b[0])


@njit(cache=True)
def _mul(a, b):
    return _lin(a, b[0], b, a[0], a[0] * b[0])


@njit(cache=True)
def _div(a, b):
    inv = 1.0 / b[0]
    q = a[0] * inv
    return _lin(a, inv, b, -q * inv, q)


@njit(cache=True)
def _scale(a, c):
    return _chain(a, a[0] * c, c)


@njit(cache=True)
def _sin(a):
    return _chain(a, math.sin(a[0]), math.cos(a[0]))


@njit(cache=True)
def _cos(a):
    return _chain(a, math.cos(a[0]), -math.sin(a[0]))


@njit(cache=True)
def _atan(a):
    return _chain(a, math.atan(a[0]), 1.0 / (1.0 + a[0] * a[0]))


@njit(cache=True)
def _tanh(a):
    t = math.tanh(a[0])
    return _chain(a, t, 1.0 - t * t)


@njit(cache=True)
def _floor_at(a, low):
    if a[0] > low:
        return a
    return (low, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True)
def _magic(p, start, a):
    """Magic Formula ``D sin(C atan(B x - E (B x - atan(B x))))`` and its slope (tasks.tyre)."""
    B, C, D, E = p[start], p[start + 1], p[start + 2], p[start + 3]
    bx = B * a[0]
    phi = bx - E * (bx - math.atan(bx))
    dphi = B * (1.0 - E + E / (1.0 + bx * bx))
    angle = C * math.atan(phi)
    return _chain(a, D * math.sin(angle), D * math.cos(angle) * C * dphi / (1.0 + phi * phi))


@njit(cache=True)
def _held(p, u):
    """The action's terms, the same in every RK4 stage of a step (the action is held): the
    steering angle, its sine and cosine, the drive force at the commanded slip and that slip,
    as duals."""
    delta, kappa = _seed(u[0], 3), _seed(u[1], 4)
    return delta, _sin(delta), _cos(delta), _magic(p, DRIVE, kappa), kappa


@njit(cache=True)
def _vehicle(p, beta, v, rho, held):
    """(beta_dot, v_dot, rho_dot) as duals: ``dhp.surrogate.bicycle._vehicle`` term by term,
    the action's terms from :func:`_held`."""
    delta, sin_delta, cos_delta, f_d, kappa = held
    if p[DRIVE_STEER] != 0:  # the drive steers the wheels in a turn: by drive_steer kappa rho
        delta = _add(delta, _scale(_mul(kappa, rho), p[DRIVE_STEER]))
        sin_delta, cos_delta = _sin(delta), _cos(delta)
    give = p[DRIVE_GIVE]
    if give > 0:  # the wheels' speed servo gives way: the tyres see kappa v / (v + give)
        v_low = _floor_at(v, p[LOW_SPEED])
        share = _chain(v_low, v_low[0] / (v_low[0] + give), give / (v_low[0] + give) ** 2)
        f_d = _magic(p, DRIVE, _mul(kappa, share))
    sb, cb = _sin(beta), _cos(beta)
    ux = _floor_at(_mul(v, cb), p[LOW_SPEED])
    vs = _mul(v, sb)
    alpha_f = _sub(delta, _atan(_div(_add(vs, _scale(rho, p[L_F])), ux)))
    alpha_b = _scale(_atan(_div(_sub(vs, _scale(rho, p[L_B])), ux)), -1.0)
    f_lf = _magic(p, FRONT, alpha_f)
    f_lb = _magic(p, REAR, alpha_b)
    f_drag = _add(_mul(_scale(v, p[DRAG]), v), _scale(_tanh(_scale(v, 2.0)), p[ROLLING]))
    d_b = _sub(delta, beta)
    cdb, sdb = _cos(d_b), _sin(d_b)
    passive = _sub(_add(_scale(_mul(f_lf, sdb), -1.0), _mul(f_lb, sb)), f_drag)  # v_dot m, less the drive's part
    if p[CG_HEIGHT] > 0:
        first = _scale(_add(_mul(f_d, cdb), passive), 1.0 / p[MASS])
        f_d = _mul(f_d, _chain(first, 1.0 - first[0] * (p[CG_HEIGHT] / (_G * p[L_B])),
                               -(p[CG_HEIGHT] / (_G * p[L_B]))))
    lateral = _add(_add(_mul(f_lf, cdb), _mul(f_lb, cb)), _mul(f_d, sdb))
    beta_dot = _sub(_div(lateral, _scale(_floor_at(v, p[LOW_SPEED]), p[MASS])), rho)
    v_dot = _scale(_add(_mul(f_d, cdb), passive), 1.0 / p[MASS])
    yaw = _add(_sub(_mul(_scale(cos_delta, p[L_F]), f_lf), _scale(f_lb, p[L_B])),
               _mul(_scale(sin_delta, p[L_F]), f_d))
    rho_dot = _scale(yaw, 1.0 / p[INERTIA])
    return beta_dot, v_dot, rho_dot


# -- one car's derivatives: f(x, u, k) and its Jacobian (6, 9) ---------------------------------

@njit(cache=True)
def _put(f, J, row, d):
    """Row ``row`` of ``f`` and ``J`` from a dual over (beta, v, rho, delta, kappa): columns 0, 1, 2, 6, 7."""
    f[row] = d[0]
    J[row, 0], J[row, 1], J[row, 2], J[row, 6], J[row, 7] = d[1], d[2], d[3], d[4], d[5]


@njit(cache=True)
def _derivatives(p, frenet, x, held, k, f, J):
    """``f`` (6,) and ``J`` (6, 9) w.r.t. ``[x, u, k]`` (the last column is zero in world mode),
    the action ``u`` as :func:`_held` gives it."""
    beta, v, rho = _seed(x[0], 0), _seed(x[1], 1), _seed(x[2], 2)
    bd, vd, rd = _vehicle(p, beta, v, rho, held)
    J[:, :] = 0.0
    _put(f, J, 0, bd)
    _put(f, J, 1, vd)
    _put(f, J, 2, rd)
    vel = x[1]
    if frenet:
        # s_dot = v cos(theta) / (1 - k y_e), y_e_dot = v sin(theta), psi_e_dot = rho - k s_dot
        y_e, theta = x[4], x[0] + x[5]
        c, s = math.cos(theta), math.sin(theta)
        den = 1.0 - k * y_e
        s_dot = vel * c / den
        f[3], f[4], f[5] = s_dot, vel * s, x[2] - k * s_dot
        ds_dtheta = -vel * s / den
        J[3, 0], J[3, 5], J[3, 1] = ds_dtheta, ds_dtheta, c / den
        J[3, 4], J[3, 8] = s_dot * k / den, s_dot * y_e / den
        J[4, 0], J[4, 5], J[4, 1] = vel * c, vel * c, s
        for col in (0, 1, 4, 5, 8):
            J[5, col] = -k * J[3, col]
        J[5, 2] = 1.0
        J[5, 8] -= s_dot
    else:
        # psi_dot = rho, x0_dot = v cos(heading), y0_dot = v sin(heading)
        heading = x[0] + x[3]
        c, s = math.cos(heading), math.sin(heading)
        f[3], f[4], f[5] = x[2], vel * c, vel * s
        J[3, 2] = 1.0
        J[4, 0], J[4, 3], J[4, 1] = -vel * s, -vel * s, c
        J[5, 0], J[5, 3], J[5, 1] = vel * c, vel * c, s


@njit(cache=True)
def derivatives(p, frenet, X, u, k, jac):
    """``X_dot`` (N, 6) and, with ``jac``, the Jacobian (N, 6, 9) w.r.t. ``[X, u, k]``
    (world mode: the last column is zero)."""
    n = X.shape[0]
    xdot = np.empty((n, 6))
    J_all = np.zeros((n if jac else 0, 6, 9))
    J = np.empty((6, 9))
    for i in range(n):
        _derivatives(p, frenet, X[i], _held(p, u[i]), k[i], xdot[i], J)
        if jac:
            for r in range(6):
                for c in range(9):
                    J_all[i, r, c] = J[r, c]
    return xdot, J_all


@njit(cache=True, nogil=True)
def _rk4_cars(p, frenet, X, u, k, k_tangent, dt, jac, start, stop, X_next, dX, dU, f_start):
    """Cars ``start .. stop - 1`` of :func:`rk4`, written into ``X_next``, ``dX``, ``dU`` and, if it
    has rows, ``f_start`` (the derivatives at the start: the first stage's)."""
    f = np.empty(6)
    J = np.empty((6, 9))
    x_stage = np.empty(6)
    total = np.empty(6)
    T = np.empty((6, 8))  # d x_stage / d[X, u]
    dk = np.empty((6, 8))
    d_total = np.empty((6, 8))
    weights = (1.0, 2.0, 2.0, 1.0)
    offsets = (0.5, 0.5, 1.0, 0.0)
    for i in range(start, stop):
        held = _held(p, u[i])
        for r in range(6):
            x_stage[r] = X[i, r]
        total[:] = 0.0
        if jac:
            T[:, :] = 0.0
            for r in range(6):
                T[r, r] = 1.0
            d_total[:, :] = 0.0
        for stage in range(4):
            w = weights[stage]
            _derivatives(p, frenet, x_stage, held, k[i], f, J)
            if stage == 0 and f_start.shape[0] > 0:
                for r in range(6):
                    f_start[i, r] = f[r]
            for r in range(6):
                total[r] += w * f[r]
            if jac:
                for r in range(6):
                    q_stop = 3 if r < 3 else 6  # the vehicle rows depend on beta, v, rho alone
                    for c in range(8):
                        acc = J[r, 8] * k_tangent[i, c]
                        for q in range(q_stop):
                            acc += J[r, q] * T[q, c]
                        if c >= 6:
                            acc += J[r, c]
                        dk[r, c] = acc
                        d_total[r, c] += w * acc
            if stage < 3:
                h = offsets[stage] * dt
                for r in range(6):
                    x_stage[r] = X[i, r] + h * f[r]
                if jac:
                    for r in range(6):
                        for c in range(8):
                            T[r, c] = h * dk[r, c]
                        T[r, r] += 1.0
        for r in range(6):
            X_next[i, r] = X[i, r] + (dt / 6.0) * total[r]
        if jac:
            for r in range(6):
                for c in range(8):
                    value = (dt / 6.0) * d_total[r, c]
                    if c < 6:
                        dX[i, r, c] = value + (1.0 if r == c else 0.0)
                    else:
                        dU[i, r, c - 6] = value


@njit(cache=True)
def rk4(p, frenet, X, u, k, k_tangent, dt, jac):
    """One RK4 step for N cars with ``u`` and the curvature ``k`` (N,) held; ``k_tangent``
    (N, 8) is dk/d[X, u] at the start. Returns ``X_next`` (N, 6) and, with ``jac``,
    ``dX_next/dX`` (N, 6, 6) and ``dX_next/du`` (N, 6, 2): :func:`dhp.surrogate.bicycle.rk4`.

    The tangent of a stage's input ``[x_stage, u, k]`` w.r.t. ``[X, u]`` is ``T`` (6, 8) on
    top of the rows ``[0 | I]`` of ``u`` and ``k_tangent`` of ``k``; those constant rows
    are applied directly, not multiplied."""
    n = X.shape[0]
    m = n if jac else 0
    X_next, dX, dU = np.empty((n, 6)), np.empty((m, 6, 6)), np.empty((m, 6, 2))
    _rk4_cars(p, frenet, X, u, k, k_tangent, dt, jac, 0, n, X_next, dX, dU, np.empty((0, 6)))
    return X_next, dX, dU


@njit(cache=True, nogil=True)
def simulate(p, X0, U, dt):
    """Open-loop world-frame drives (``dhp.surrogate.identify.simulate``): for W starts ``X0``
    (W, 3: beta, v, rho) under actions ``U`` (W, H, 2), ``(beta, v, rho, a_y)`` (W, H, 4) at
    each step's start, ``a_y = v (beta_dot + rho)`` from the step's first RK4 stage."""
    W, H = U.shape[0], U.shape[1]
    out = np.empty((W, H, 4))
    X, X_next, f_start = np.zeros((W, 6)), np.empty((W, 6)), np.empty((W, 6))
    for w in range(W):
        X[w, 0], X[w, 1], X[w, 2] = X0[w, 0], X0[w, 1], X0[w, 2]
    k, k_tangent, dX, dU = np.zeros(W), np.zeros((W, 8)), np.empty((0, 6, 6)), np.empty((0, 6, 2))
    for h in range(H):
        u = np.ascontiguousarray(U[:, h])
        _rk4_cars(p, False, X, u, k, k_tangent, dt, False, 0, W, X_next, dX, dU, f_start)
        for w in range(W):
            out[w, h, 0], out[w, h, 1], out[w, h, 2] = X[w, 0], X[w, 1], X[w, 2]
            out[w, h, 3] = X[w, 1] * (f_start[w, 0] + X[w, 2])
        X, X_next = X_next, X
    return out


SIMULATE_PARALLEL = 64  # starts: from here on :func:`simulate_windows` splits them over threads
PARALLEL_BATCH = 2000  # cars: from here on :func:`step` and :func:`transition` split the batch over threads


@lru_cache(maxsize=1)
def _threads(n: int):
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(n, thread_name_prefix="kernels")


# A forked child (the sweep's and validation's process pools fork) has none of its parent's threads:
# the parent's executor there would queue work that no thread takes, so the child makes its own.
os.register_at_fork(after_in_child=_threads.cache_clear)


def on_threads(n: int, run, threads: int | None = None, shares: int | None = None) -> list:
    """``run(lo, hi)`` for ``shares`` consecutive shares of ``n`` items (default: one per thread)
    on ``threads`` threads (default: numba's thread count; the calling thread takes the first
    share, a pool the others); their results, in order. ``run`` calls a ``nogil`` kernel on its
    share: every car's (or window's) numbers are its own, so the result is the serial kernel's
    to the bit, whatever the split. (These were ``parallel=True`` kernels: each compiled for 3-7 s
    on first use, on top of the serial kernel it repeats; threads over the serial kernel compile
    nothing more, and run as fast: ``benchmarks/surrogate.py``.)"""
    threads = get_num_threads() if threads is None else threads
    shares = threads if shares is None else shares
    size = max(1, -(-n // shares))
    parts = [(lo, min(n, lo + size)) for lo in range(0, n, size)]
    if threads <= 1 or len(parts) <= 1:
        return [run(lo, hi) for lo, hi in parts]
    rest = [_threads(threads - 1).submit(run, *part) for part in parts[1:]]
    try:
        first = run(*parts[0])
    finally:
        others = [future.result() for future in rest]  # every share done before the outputs are read
    return [first, *others]


def simulate_windows(p, X0, U, dt, threads: int | None = None):
    """:func:`simulate`, from ``SIMULATE_PARALLEL`` starts split over ``threads`` (default:
    numba's thread count) threads (:func:`on_threads`), each running the compiled drive of its
    share without the GIL (an identification fit's hundreds of 1 s windows). The same numbers:
    every start's drive is its own."""
    W = X0.shape[0]
    threads = get_num_threads() if threads is None else threads
    if W < SIMULATE_PARALLEL or threads <= 1:
        return simulate(p, X0, U, dt)
    return np.concatenate(on_threads(W, lambda lo, hi: simulate(p, X0[lo:hi], U[lo:hi], dt), threads))


_NO_ROWS = np.empty((0, 6))


def step(p, frenet, X, u, k, k_tangent, dt, jac):
    """:func:`rk4`, or for batches of ``PARALLEL_BATCH`` cars or more its cars split over
    threads (:func:`on_threads`; small batches would pay more to start the threads than they save)."""
    n = X.shape[0]
    if n < PARALLEL_BATCH:
        return rk4(p, frenet, X, u, k, k_tangent, dt, jac)
    m = n if jac else 0
    X_next, dX, dU = np.empty((n, 6)), np.empty((m, 6, 6)), np.empty((m, 6, 2))
    on_threads(n, lambda lo, hi: _rk4_cars(p, frenet, X, u, k, k_tangent, dt, jac, lo, hi, X_next, dX, dU,
                                           _NO_ROWS))
    return X_next, dX, dU


# R = [beta, v, rho, y_e, psi_e, v_e, v_dot] from X = [beta, v, rho, s, y_e, psi_e]: the X
# component each of R's first six rows is, and the X coordinate each of R's coordinates is
# (v_e and v_dot are outputs, not coordinates: their columns of dR/dR are zero).
R_ROWS_OF_X = (0, 1, 2, 4, 5, 1)  # the X component R's rows 0-5 are (v_e = v - v_hat moves with v)
R_COORDINATES_OF_X = (0, 1, 2, 4, 5)  # the X coordinate each of R's coordinates 0-4 is


@njit(cache=True)
def _augment_cars(p, X_next, u, k_next, dX, dU, jac, start, stop, v_dot, dR_dR, dR_du, share, d_before):
    """DHP's view of a step for cars ``start .. stop - 1`` (``dhp.surrogate.bicycle.Surrogate.step``):
    ``v_dot`` at ``X_next`` under the held ``u`` on curvature ``k_next``, and ``dR'/dR`` and
    ``dR'/du`` from the Frenet step's ``dX`` and ``dU``; ``v_dot``'s row is the model's gradient
    at ``X_next`` chained through the step. ``dR_dR``'s last two columns
    (``v_e`` and ``v_dot`` are outputs, not coordinates) are zero. With a drive delay (``share``
    > 0) the step was driven under the slip :func:`drive_slip` mixes from ``u``'s
    and the one before, ``dU``'s slip column is the step's derivative by that mix, and ``v_dot``
    (the period's end, the command's slip acting) is under ``u``: the slip column is split
    between ``dR_du`` (the command's) and ``d_before`` (N, 7: the slip before's)."""
    f = np.empty(6)
    J = np.empty((6, 9))
    for i in range(start, stop):
        _derivatives(p, True, X_next[i], _held(p, u[i]), k_next[i], f, J)
        v_dot[i] = f[1]
        if not jac:
            continue
        for r in range(7):
            dR_dR[i, r, 5], dR_dR[i, r, 6] = 0.0, 0.0
        for r in range(6):
            x = R_ROWS_OF_X[r]
            for c in range(5):
                dR_dR[i, r, c] = dX[i, x, R_COORDINATES_OF_X[c]]
            dR_du[i, r, 0], dR_du[i, r, 1] = dU[i, x, 0], dU[i, x, 1]
        for c in range(5):
            acc = 0.0
            for q in range(6):
                acc += J[1, q] * dX[i, q, R_COORDINATES_OF_X[c]]
            dR_dR[i, 6, c] = acc
        for j in range(2):
            acc = J[1, 6 + j]
            for q in range(6):
                acc += J[1, q] * dU[i, q, j]
            dR_du[i, 6, j] = acc
        if share > 0:
            for r in range(7):
                through = dR_du[i, r, 1] - (J[1, 7] if r == 6 else 0.0)  # through the step's state
                dR_du[i, r, 1] = dR_du[i, r, 1] - share * through
                d_before[i, r] = share * through


# -- DHP's whole step along roads, fused --------------------------------------------------------

BLOCK = 64  # cars per pass of the fused step: its per-step Jacobians stay in cache between the parts


@njit(cache=True)
def drive_slip(slip, before, share):
    """The slip the body sees over a period whose drive acts ``share`` of it late: the command
    ``slip`` after the one ``before`` it (the period's mean: ``BicycleParams.drive_delay``)."""
    return (1.0 - share) * slip + share * before


@njit(cache=True, nogil=True)
def _transition_cars(p, road, X, u, v_hat, dt, jac, start, stop, X_next, R, dR_dR, dR_du, share, before, d_before):
    """Cars ``start .. stop - 1`` of :func:`transition`, ``BLOCK`` cars at a time: the held
    curvature and its tangent, the RK4 step with its Jacobians, the curvature at the new
    state and :func:`_augment_cars`; the Frenet Jacobians of a block never leave it. With a
    drive delay (``share`` > 0) the step is driven under the slip mixed from ``u``'s and
    ``before``'s (N,), and ``d_before`` (N, 7) gets ``dR'`` by ``before``."""
    m = BLOCK
    mj = m if jac else 0
    k, k_next, v_dot = np.empty(m), np.empty(m), np.empty(m)
    k_tangent = np.zeros((m, 8))
    dX, dU, no_rows = np.empty((mj, 6, 6)), np.empty((mj, 6, 2)), np.empty((0, 6))
    u_body = np.empty((m, 2))
    for a in range(start, stop, m):
        b = min(a + m, stop)
        for j in range(b - a):
            v = X[a + j, 1]
            k[j], d_s, d_ahead = mean_curvature_derivative_at(road, a + j, X[a + j, 3], abs(v) * dt)
            k_tangent[j, 3] = d_s
            k_tangent[j, 1] = d_ahead * dt * np.sign(v)
        if share > 0:
            for j in range(b - a):
                u_body[j, 0] = u[a + j, 0]
                u_body[j, 1] = drive_slip(u[a + j, 1], before[a + j], share)
            _rk4_cars(p, True, X[a:b], u_body[:b - a], k, k_tangent, dt, jac, 0, b - a, X_next[a:b], dX, dU, no_rows)
        else:
            _rk4_cars(p, True, X[a:b], u[a:b], k, k_tangent, dt, jac, 0, b - a, X_next[a:b], dX, dU, no_rows)
        for j in range(b - a):
            k_next[j] = curvature_at(road, a + j, X_next[a + j, 3])
        _augment_cars(p, X_next[a:b], u[a:b], k_next, dX, dU, jac, 0, b - a, v_dot, dR_dR[a:b], dR_du[a:b], share,
                      d_before[a:b])
        for j in range(b - a):
            i, x = a + j, X_next[a + j]
            R[i, 0], R[i, 1], R[i, 2], R[i, 3] = x[0], x[1], x[2], x[4]
            R[i, 4] = math.pi - np.mod(math.pi - x[5], 2.0 * math.pi)  # tasks.guidance.wrap_angle
            R[i, 5], R[i, 6] = x[1] - v_hat[i], v_dot[j]


@njit(cache=True)
def _transition_outputs(n, jac, share):
    m = n if jac else 0
    return (np.empty((n, 6)), np.empty((n, 7)), np.empty((m, 7, 7)), np.empty((m, 7, 2)),
            np.zeros((m if share > 0 else 0, 7)))


@njit(cache=True)
def transition_serial(p, road, X, u, v_hat, dt, jac, share, before):
    """:func:`transition` on one thread (what other kernels call)."""
    n = X.shape[0]
    X_next, R, dR_dR, dR_du, d_before = _transition_outputs(n, jac, share)
    _transition_cars(p, road, X, u, v_hat, dt, jac, 0, n, X_next, R, dR_dR, dR_du, share, before, d_before)
    return X_next, R, dR_dR, dR_du, d_before


def transition(p, road, X, u, v_hat, dt, jac, share=0.0, before=None):
    """DHP's step along roads in one compiled pass: ``(X_next (N, 6), R (N, 7), dR'/dR (N, 7, 7),
    dR'/du (N, 7, 2), dR'/d before (N, 7))`` for cars on the road table ``road`` (``tasks.track.Batch.table``), the
    curvature held over the step as :meth:`dhp.surrogate.bicycle.Surrogate.frenet_step` holds
    it (without ``jac`` the Jacobians are empty; the last is empty without a drive delay:
    ``share`` of the period under the slip ``before`` (N,), :func:`_augment_cars`). The same
    numbers as the step's parts called one by one (tested); over every thread from
    ``PARALLEL_BATCH`` cars, like :func:`step`."""
    before = np.zeros(0) if before is None else np.ascontiguousarray(before, dtype=float)
    share, n = float(share), X.shape[0]
    if n < PARALLEL_BATCH:
        return transition_serial(p, road, X, u, v_hat, dt, jac, share, before)
    out = _transition_outputs(n, jac, share)
    on_threads(n, lambda lo, hi: _transition_cars(p, road, X, u, v_hat, dt, jac, lo, hi, *out[:4], share, before,
                                                  out[4]))
    return out
