"""The contract both plants speak (the MuJoCo task and the surrogate): one source for each rule.

* Control period ``CONTROL_TIMESTEP`` (20 ms) for both plants.
* State ``R = [beta rad, v m/s, rho rad/s, y_e m, psi_e rad, v_e m/s, v_dot m/s^2]``
  (``STATE_NAMES``) and action ``u = [delta_f rad, kappa]`` (``ACTION_NAMES``).
* The action's bounds, ``ACTION_SPEC``: the front wheel angle of the single-track
  model within ``STEER_LIMIT`` and the front longitudinal slip within ``KAPPA_LIMITS``.
  The task reports this spec; every controller, learner and optimiser clips to it
  (:func:`clip_action`), as dm_control users read an environment's ``action_spec()``.

Light on purpose (numpy and dm_env's specs only): the numpy surrogate imports it
without loading MuJoCo.
"""

from __future__ import annotations

import numpy as np
from dm_env import specs

CONTROL_TIMESTEP = 0.02  # s: 50 Hz, one period for both plants (10 physics steps of 2 ms)
STATE_NAMES = ("beta", "v", "rho", "y_e", "psi_e", "v_e", "v_dot")
ACTION_NAMES = ("delta_f", "kappa")
STEER_LIMIT = 0.5  # rad, front wheel angle of the equivalent single-track model
STEER_RATE = 1.0  # rad/s, road-wheel slew limit (about 16 rad/s at a 16:1 steering wheel)
KAPPA_LIMITS = (-1.0, 1.0)  # -1 is a locked wheel, 0 free rolling
SPEED_RANGE = (5.0, 45.0)  # m/s: nominal speeds the car is built and tested for; slower is a stall

ACTION_SPEC = specs.BoundedArray(
    shape=(2,), dtype=np.float64,
    minimum=[-STEER_LIMIT, KAPPA_LIMITS[0]],
    maximum=[STEER_LIMIT, KAPPA_LIMITS[1]],
    name="delta_f,kappa",
)


def clip_action(u: np.ndarray) -> np.ndarray:
    """Actions ``u`` (..., 2) clipped to ``ACTION_SPEC``'s bounds."""
    return np.clip(u, ACTION_SPEC.minimum, ACTION_SPEC.maximum)
