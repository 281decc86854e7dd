"""Per-road figures of merit, the same for every plant and controller.

What "sustained" lateral acceleration and the lane requirement mean is
``tasks.criteria``'s; this module applies them to a :class:`~dhp.evaluate.rollout.Trace`.
"""

from __future__ import annotations

import numpy as np

from dhp.evaluate.rollout import Trace
from tasks.cost import LAT_ACC_LIMIT, u2_steady_speed  # LAT_ACC_LIMIT: the paper's comfort limit (U2's too)
from tasks.criteria import (
    ENVELOPE_LATERAL_ERROR,
    LAT_ACC_TOLERANCE,
    LATERAL_ERROR_LIMIT,
    sustained_lat_acc,
)


def u2_steady_lat_acc(trace: Trace) -> float:
    """What an exact U2 optimiser holds in steady state on the road's sharpest turn (m/s^2):
    ``v*^2 |k|`` with ``v* = tasks.cost.u2_steady_speed``; the level below which the
    sustained lateral acceleration of a U2-tuned controller cannot be expected to stay."""
    k = np.abs(trace.road[:, 3])
    i = int(np.argmax(k))
    if k[i] == 0:
        return 0.0
    return float(u2_steady_speed(k[i], trace.road[i, 2]) ** 2 * k[i])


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
        "u2_steady_lat_acc": u2_steady_lat_acc(trace),
        "crashed": trace.status == "crashed",
        "status": trace.status,
    }
    m["passed"] = bool(
        not m["crashed"] and trace.status == "finished"
        and m["max_abs_ye"] <= LATERAL_ERROR_LIMIT and sustained <= LAT_ACC_LIMIT
    )
    m["lat_acc_over_u2_steady"] = sustained - m["u2_steady_lat_acc"]
    m["meets_lateral_goal"] = bool(  # the envelope goal's lane half
        not m["crashed"] and trace.status == "finished" and m["max_abs_ye"] <= ENVELOPE_LATERAL_ERROR)
    m["meets_envelope_goal"] = bool(m["meets_lateral_goal"] and m["lat_acc_over_u2_steady"] <= LAT_ACC_TOLERANCE)
    return m


def passes_sweep(m: dict) -> bool:
    """The sweep's criterion on a drive's :func:`road_metrics`: no crash, the road finished, max |y_e|
    within the paper's lane (the paper's lateral-acceleration limit left out: perturbed cars)."""
    return bool(not m["crashed"] and m["status"] == "finished" and m["max_abs_ye"] <= LATERAL_ERROR_LIMIT)
