"""A batch of roads' queries compiled (numba): what the surrogate asks of its roads every step.

:class:`tasks.track.Batch` answers with :class:`~tasks.track.Track`'s own numpy formulas on one
table of every car's segments: a dozen small numpy calls per query, and a surrogate step asks
for five queries (the held curvature and its derivatives, the two previews, the heading and
the curvature). These kernels are the same formulas per car in one compiled loop, on the same
table; ``tests/test_road_kernels.py`` holds them equal to the numpy path (and so to
``tasks.guidance`` and :class:`Track`, road by road). Compiled on first use, cached on disk.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _index(table_s0, first, last, offset, s):
    """Table index of the segment holding the car's arc length ``s`` (clamped to its road)."""
    i = np.searchsorted(table_s0, s + offset, side="right") - 1
    return min(max(i, first), last)


@njit(cache=True)
def _integral(t, car, q, absolute):
    """Heading (or, ``absolute``, total turning) at ``q`` (clamped to the road): ``Track.heading_at``
    and ``Track.turned_at``."""
    table_s0, first, last, offset, length, curvatures, s0, h0, turned_before = t
    q = min(max(q, 0.0), length[car])
    i = _index(table_s0, first[car], last[car], offset[car], q)
    if absolute:
        return turned_before[i] + abs(curvatures[i]) * (q - s0[i])
    return h0[i] + curvatures[i] * (q - s0[i])


@njit(cache=True)
def curvature_at(t, car, s):
    table_s0, first, last, offset = t[0], t[1], t[2], t[3]
    return t[5][_index(table_s0, first[car], last[car], offset[car], s)]


@njit(cache=True)
def _mean(t, car, s, ahead, absolute):
    """Mean (signed, or of ``|k|``) over ``[s, min(s + ahead, L)]``: ``Track._window_mean``."""
    length = t[4][car]
    far = min(s + max(ahead, 0.0), length)
    span = far - min(s, length)
    if span > 1e-9:
        return (_integral(t, car, far, absolute) - _integral(t, car, s, absolute)) / span
    k = curvature_at(t, car, s)
    return abs(k) if absolute else k


@njit(cache=True)
def _terms_at(t, car, si, speed, preview_time, speed_preview_time, hold_time):
    """One car's ``(k_ahead, k_sharp, heading, curvature)`` at ``si``, moving at ``speed`` >= 0."""
    curvature = curvature_at(t, car, si)
    heading = _integral(t, car, si, False)
    k_ahead = curvature if preview_time <= 0 else _mean(t, car, si, preview_time * speed, False)
    if speed_preview_time <= 0:
        k_sharp = abs(curvature)
    else:
        back = max(si - hold_time * speed, 0.0)
        ahead = _mean(t, car, si, speed_preview_time * speed, True)
        k_sharp = max(ahead, _mean(t, car, back, si - back, True))
    return k_ahead, k_sharp, heading, curvature


@njit(cache=True)
def road_observation(t, s, v, v_hat, preview_time, speed_preview_time, hold_time):
    """Per car the task's road observation ``[rho_hat, psi_hat, v_hat, curvature, rho_ahead]``
    (N, 5), with ``rho_hat = v k_ahead`` (``k_ahead``: ``tasks.guidance.preview_curvature``) and
    ``rho_ahead = |v| k_sharp`` (``k_sharp``: ``tasks.guidance.sharpness_ahead``)."""
    n = s.shape[0]
    out = np.empty((n, 5))
    for car in range(n):
        k_ahead, k_sharp, heading, curvature = _terms_at(t, car, s[car], abs(v[car]), preview_time,
                                                         speed_preview_time, hold_time)
        out[car, 0], out[car, 1], out[car, 2] = v[car] * k_ahead, heading, v_hat[car]
        out[car, 3], out[car, 4] = curvature, abs(v[car]) * k_sharp
    return out


@njit(cache=True)
def mean_curvature_derivative_at(t, car, s, ahead):
    """For car ``car``: the mean curvature over ``[s, s + ahead]`` and its derivatives w.r.t.
    ``s`` and ``ahead``: ``Track.mean_curvature_derivatives`` for one car."""
    length = t[4][car]
    mean, d_s, d_ahead = _mean(t, car, s, ahead, False), 0.0, 0.0
    far = min(s + max(ahead, 0.0), length)
    span = far - min(s, length)
    if span > 1e-9:
        k_far = curvature_at(t, car, far)
        if s + ahead < length and ahead > 0:
            d_s = (k_far - curvature_at(t, car, s)) / span
            d_ahead = (k_far - mean) / span
        else:
            d_s = (mean - curvature_at(t, car, s)) / span
    return mean, d_s, d_ahead


@njit(cache=True)
def mean_curvature_derivatives(t, s, ahead):
    """Per car: :func:`mean_curvature_derivative_at`, each (N,)."""
    n = s.shape[0]
    mean, d_s, d_ahead = np.empty(n), np.empty(n), np.empty(n)
    for car in range(n):
        mean[car], d_s[car], d_ahead[car] = mean_curvature_derivative_at(t, car, s[car], ahead[car])
    return mean, d_s, d_ahead


@njit(cache=True)
def follow_terms(t, lengths, x0, y0, x, y, psi, v, near, preview_time, speed_preview_time, hold_time, reach,
                 straight_turn):
    """One car at ``(x, y, psi)`` moving at ``v``, followed along its road (one road's table,
    ``Track.kernel_tables``) from arc length ``near``: ``Track.project`` (the foot point within
    ``reach`` of ``near``, ``_foot_on_segments``' formulas) then ``tasks.guidance``'s previews,
    for one car. Returns ``(s, y_e, psi_e, psi_road, curvature, rho_hat, rho_ahead)``."""
    s0, h0, curvatures, length = t[6], t[7], t[5], t[4][0]
    window_lo = min(max(near - reach, 0.0), length)
    window_hi = min(max(near + reach, 0.0), length)
    m = lengths.shape[0]
    first = min(max(np.searchsorted(s0, window_lo, side="right") - 1, 0), m - 1)
    last = min(max(np.searchsorted(s0, window_hi, side="right") - 1, 0), m - 1)
    best, best_i, best_local, best_x, best_y = np.inf, 0, 0.0, 0.0, 0.0
    for i in range(first, last + 1):
        seg, k, h = lengths[i], curvatures[i], h0[i]
        lo = min(max(window_lo - s0[i], 0.0), seg)
        hi = min(max(window_hi - s0[i], 0.0), seg)
        hint = min(max(near - s0[i], lo), hi)
        if abs(k) * seg > straight_turn:
            cx = x0[i] - np.sin(h) / k
            cy = y0[i] + np.cos(h) / k
            sign = 1.0 if k > 0 else -1.0
            turned = (np.arctan2(y - cy, x - cx) + sign * np.pi / 2 - h) * sign
            mid = 0.5 * abs(k) * seg
            turned = (turned - mid + np.pi) % (2 * np.pi) + mid - np.pi
            turned += 2 * np.pi * round((abs(k) * hint - turned) / (2 * np.pi))
            local = turned / abs(k)
        else:
            local = (x - x0[i]) * np.cos(h) + (y - y0[i]) * np.sin(h)
        local = min(max(local, lo), hi)
        half = 0.5 * k * local
        chord = local * (np.sin(half) / half if half != 0.0 else 1.0)
        fx = x0[i] + chord * np.cos(h + half)
        fy = y0[i] + chord * np.sin(h + half)
        dist2 = (x - fx) ** 2 + (y - fy) ** 2
        if dist2 < best:
            best, best_i, best_local, best_x, best_y = dist2, i, local, fx, fy
    heading = h0[best_i] + curvatures[best_i] * best_local
    y_e = np.cos(heading) * (y - best_y) - np.sin(heading) * (x - best_x)
    s = s0[best_i] + best_local
    speed = abs(v)
    k_ahead, k_sharp, _, _ = _terms_at(t, 0, s, speed, preview_time, speed_preview_time, hold_time)
    psi_e = np.pi - (np.pi - (psi - heading)) % (2.0 * np.pi)
    return s, y_e, psi_e, heading, curvatures[best_i], v * k_ahead, speed * k_sharp
