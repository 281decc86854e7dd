"""The paper's guidance requirements (section 3) and how the testbed measures them.

* Lane: ``|y_e| <= LATERAL_ERROR_LIMIT`` (1 m) throughout; a crash is
  ``|y_e| > tasks.guidance.CRASH_LATERAL_ERROR`` (1.5 m).
* Comfort: no *sustained* lateral acceleration above ``tasks.cost.LAT_ACC_LIMIT``
  (4.5 m/s^2). The paper leaves "sustained" open; ours is the largest magnitude of
  the mean over any ``SUSTAIN_WINDOW`` (1 s) of the trace (every full window, so it
  does not matter whether a window is labelled by its start, middle or end).
* The envelope goal (below) measures it against U2's own steady level instead.
"""

from __future__ import annotations

import numpy as np

SUSTAIN_WINDOW = 1.0  # s
LATERAL_ERROR_LIMIT = 1.0  # m, the paper's lane requirement
# The envelope goal (issue 16), on every road: max |y_e| within this, and the sustained lateral
# acceleration at most this much above what an exact U2 optimiser holds in steady state on the
# road's sharpest turn (``tasks.cost.u2_steady_speed``): the paper's U2 itself holds more than
# 4.5 m/s^2 there, so a fixed limit cannot be met by any U2 minimiser.
ENVELOPE_LATERAL_ERROR = 0.3  # m
LAT_ACC_TOLERANCE = 0.2  # m/s^2 above U2's steady level


def moving_average(x: np.ndarray, window_steps: int) -> np.ndarray:
    """Means of every run of ``window_steps`` consecutive samples (``len(x) - window_steps + 1``
    of them); the whole mean if ``x`` is shorter than one window."""
    x = np.asarray(x, dtype=float)
    if window_steps <= 1:
        return x.copy()
    if len(x) < window_steps:
        return np.array([x.mean()]) if len(x) else x.copy()
    c = np.cumsum(np.concatenate([[0.0], x]))
    return (c[window_steps:] - c[:-window_steps]) / window_steps


def sustained_lat_acc(lat_acc: np.ndarray, dt: float) -> float:
    """Largest magnitude of the ``SUSTAIN_WINDOW`` mean of lateral acceleration sampled every ``dt`` s."""
    window = max(1, int(round(SUSTAIN_WINDOW / dt)))
    return float(np.max(np.abs(moving_average(lat_acc, window))))
