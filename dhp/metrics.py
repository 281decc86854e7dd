"""Per-road figures of merit, the same for every plant and controller.

"Sustained" lateral acceleration (the paper leaves it open) is the largest
magnitude of its 1 s centred moving average.
"""

from __future__ import annotations

import numpy as np

from dhp.rollout import Trace
from tasks.cost import LAT_ACC_LIMIT  # m/s^2, the paper's comfort limit (U2's threshold too)

SUSTAIN_WINDOW = 1.0  # s
LATERAL_ERROR_LIMIT = 1.0  # m, the paper's lane requirement


def moving_average(x: np.ndarray, window_steps: int) -> np.ndarray:
    """Mean over windows of ``window_steps`` samples (valid part only; the whole mean if shorter)."""
    x = np.asarray(x, dtype=float)
    if window_steps <= 1:
        return x.copy()
    if len(x) < window_steps:
        return np.array([x.mean()]) if len(x) else x.copy()
    c = np.cumsum(np.concatenate([[0.0], x]))
    return (c[window_steps:] - c[:-window_steps]) / window_steps


def sustained_lat_acc(lat_acc: np.ndarray, dt: float) -> float:
    """Largest magnitude of the ``SUSTAIN_WINDOW`` moving average of lateral acceleration."""
    window = max(1, int(round(SUSTAIN_WINDOW / dt)))
    return float(np.max(np.abs(moving_average(lat_acc, window))))


def road_metrics(trace: Trace, dt: float) -> dict:
    """Figures for one episode; plain floats/bools so they go straight to JSON."""
    y_e = trace.state[:, 3]
    v = trace.state[:, 1]
    sustained = sustained_lat_acc(trace.lateral_acceleration, dt)
    m = {
        "max_abs_ye": float(np.max(np.abs(y_e))),
        "rms_ye": float(np.sqrt(np.mean(y_e ** 2))),
        "max_sustained_lat_acc": sustained,
        "mean_speed": float(np.mean(v)),
        "min_speed": float(np.min(v)),
        "max_speed": float(np.max(v)),
        "cost": float(np.sum(trace.cost) * dt),
        "duration": float(trace.time[-1]),
        "crashed": trace.status == "crashed",
        "status": trace.status,
    }
    m["passed"] = bool(
        not m["crashed"] and trace.status == "finished"
        and m["max_abs_ye"] <= LATERAL_ERROR_LIMIT and sustained <= LAT_ACC_LIMIT
    )
    return m
