"""The TSK controller's and critic's batched arithmetic compiled (numba): a DHP step's other half.

With the surrogate compiled (``dhp.surrogate.kernels``), most of a training step was the
numpy of :meth:`dhp.learn.fuzzy.TSKController.forward` and :class:`dhp.learn.critic.TSKCritic`
(about thirty small array calls on (N, 25) arrays). These kernels are the same formulas per
car in compiled loops; the numpy methods stay as the reference (``forward_reference``,
``value_reference``, ``update_reference``) and ``tests/test_learn_kernels.py`` holds the two
equal. Compiled on first use, cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _fire(rho_c, v_c, sigma_rho, sigma_v, rho_hat, v, w, dw):
    """One car's normalised firing strengths ``w`` (25,) and ``dw/dv`` (``dhp.learn.antecedents``)."""
    n = rho_c.shape[0]
    top = -np.inf
    for r in range(n):
        z_rho = (rho_hat - rho_c[r]) / sigma_rho
        z_v = (v - v_c[r]) / sigma_v
        w[r] = -0.5 * (z_rho * z_rho + z_v * z_v)
        top = max(top, w[r])
    total = 0.0
    for r in range(n):
        w[r] = math.exp(w[r] - top)
        total += w[r]
    k = rho_hat / v if abs(v) > 1e-9 else 0.0
    mean = 0.0
    for r in range(n):
        w[r] /= total
        dw[r] = -(rho_hat - rho_c[r]) / sigma_rho / sigma_rho * k - (v - v_c[r]) / sigma_v / sigma_v
        mean += w[r] * dw[r]
    for r in range(n):
        dw[r] = w[r] * (dw[r] - mean)


@njit(cache=True)
def controller_forward(gains, rho_c, v_c, sigma_rho, sigma_v, R, rho_hat, rho_ahead):
    """``u`` (N, 2), ``du/dR`` (N, 2, M) for ``R`` (N, M), the regressors ``phi`` (N, 2, 25, 3):
    ``TSKController.forward`` (steering rules on ``rho_hat``, speed rules on ``rho_ahead``)."""
    n, rules = R.shape[0], gains.shape[0]
    u = np.zeros((n, 2))
    du_dR = np.zeros((n, 2, R.shape[1]))
    phi = np.empty((n, 2, rules, 3))
    w, dw = np.empty(rules), np.empty(rules)
    reg = np.empty(3)
    for i in range(n):
        v = R[i, 1]
        for j in range(2):  # 0: steering [1, y_e, psi_e] on rho_hat; 1: speed [1, v_e, v_dot] on rho_ahead
            _fire(rho_c, v_c, sigma_rho, sigma_v, rho_hat[i] if j == 0 else rho_ahead[i], v, w, dw)
            reg[0], reg[1], reg[2] = 1.0, R[i, 3 + 2 * j], R[i, 4 + 2 * j]
            value, slope, e1, e2 = 0.0, 0.0, 0.0, 0.0
            for r in range(rules):
                g0, g1, g2 = gains[r, 3 * j], gains[r, 3 * j + 1], gains[r, 3 * j + 2]
                rule_u = g0 * reg[0] + g1 * reg[1] + g2 * reg[2]
                value += w[r] * rule_u
                slope += dw[r] * rule_u
                e1 += w[r] * g1
                e2 += w[r] * g2
                for c in range(3):
                    phi[i, j, r, c] = w[r] * reg[c]
            u[i, j] = value
            du_dR[i, j, 1] = slope
            du_dR[i, j, 3 + 2 * j] = e1
            du_dR[i, j, 4 + 2 * j] = e2
    return u, du_dR, phi


@njit(cache=True)
def critic_value(weights, r_scale, rho_c, v_c, sigma_rho, sigma_v, R, rho_hat):
    """``lambda`` (N, M) = sum_r w_r W_r (R / R_scale): ``TSKCritic.__call__``; ``R`` (N, M_in) may
    carry inputs beyond the M outputs (``TSKCritic.preview``: W_r is M x M_in). Each ``W_r x`` is
    summed over ``q`` in order, as a plain loop would, but all ``p`` at once from the weights
    transposed (``W_r^T`` rows contiguous): the compiler vectorises over ``p`` with the same sums."""
    n, rules, m, m_in = R.shape[0], weights.shape[0], weights.shape[1], R.shape[1]
    out = np.zeros((n, m))
    w, dw = np.empty(rules), np.empty(rules)
    x, acc = np.empty(m_in), np.empty(m)
    wt = np.empty((rules, m_in, m))
    for r in range(rules):
        for p in range(m):
            for q in range(m_in):
                wt[r, q, p] = weights[r, p, q]
    for i in range(n):
        _fire(rho_c, v_c, sigma_rho, sigma_v, rho_hat[i], R[i, 1], w, dw)
        for q in range(m_in):
            x[q] = R[i, q] / r_scale[q]
        for r in range(rules):
            acc[:] = 0.0
            for q in range(m_in):
                xq = x[q]
                for p in range(m):
                    acc[p] += wt[r, q, p] * xq
            wr = w[r]
            for p in range(m):
                out[i, p] += wr * acc[p]
    return out


@njit(cache=True)
def critic_update(weights, r_scale, rho_c, v_c, sigma_rho, sigma_v, R, rho_hat, target, lam, lr, eps):
    """One normalised LMS step of ``weights`` (in place) from their output ``lam`` (N, M) towards
    ``target`` (N, M), summed over the batch; returns the change: ``TSKCritic.update`` (``R``
    (N, M_in) as in :func:`critic_value`)."""
    n, rules, m, m_in = R.shape[0], weights.shape[0], weights.shape[1], R.shape[1]
    delta = np.zeros(weights.shape)
    w, dw = np.empty(rules), np.empty(rules)
    x = np.empty(m_in)
    for i in range(n):
        _fire(rho_c, v_c, sigma_rho, sigma_v, rho_hat[i], R[i, 1], w, dw)
        xx = 0.0
        for q in range(m_in):
            x[q] = R[i, q] / r_scale[q]
            xx += x[q] * x[q]
        ww = 0.0
        for r in range(rules):
            ww += w[r] * w[r]
        norm = ww * xx + eps  # |phi|^2 + eps, phi_r = w_r x
        for r in range(rules):
            for p in range(m):
                scale = lr * (target[i, p] - lam[i, p]) / norm * w[r]
                for q in range(m_in):
                    delta[r, p, q] += scale * x[q]
    weights += delta
    return delta


@njit(cache=True)
def dhp_signals(total, dR_du, du_dR, dU_dR, dU_du, lam, phi, gamma):
    """DHP's three signals for a batch (``dhp.learn.train.dhp_step``), in the order numpy's
    einsums sum them (the same numbers to the bit, tested):

    * the critic's target ``dU/dR + dU/du du/dR + gamma lambda' total`` (N, M), ``total`` being
      ``dR'/dR + dR'/du du/dR`` (computed by the caller: numpy's matmul rounds as BLAS does);
    * ``dJ/du = dU/du + gamma lambda' dR'/du`` (N, 2);
    * the controller's gradient ``sum_cars dJ/du phi`` (25, 6), gains in ``TSKController`` order.
    """
    n, m = total.shape[0], total.shape[1]
    rules = phi.shape[2]
    target, dJ_du, grad = np.empty((n, m)), np.empty((n, 2)), np.zeros((rules, 6))
    for i in range(n):
        for c in range(m):
            s = 0.0
            for j in range(2):
                s += dU_du[i, j] * du_dR[i, j, c]
            t = 0.0
            for k in range(m):
                t += lam[i, k] * total[i, k, c]
            target[i, c] = dU_dR[i, c] + s + gamma * t
        for j in range(2):
            t = 0.0
            for k in range(m):
                t += lam[i, k] * dR_du[i, k, j]
            dJ_du[i, j] = dU_du[i, j] + gamma * t
    for r in range(rules):
        for j in range(2):
            for c in range(3):
                s = 0.0
                for i in range(n):
                    s += dJ_du[i, j] * phi[i, j, r, c]
                grad[r, 3 * j + c] = s
    return target, dJ_du, grad
