"""Drive a policy through a dm_control task and keep every step as arrays."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Policy = Callable[[dict], np.ndarray]


@dataclass(frozen=True)
class Trace:
    """One episode, one row per control step (the reset observation is row 0)."""

    time: np.ndarray  # (T,) s
    state: np.ndarray  # (T, 7) R
    road: np.ndarray  # (T, 4) [rho_hat, psi_hat, v_hat, curvature]
    pose: np.ndarray  # (T, 3) [x, y, psi]
    lateral_acceleration: np.ndarray  # (T,) m/s^2
    action: np.ndarray  # (T, 2) action applied *after* row t (last row repeats)
    cost: np.ndarray  # (T,) primary cost U at row t
    status: str  # "finished", "crashed" or "timeout"

    def __len__(self) -> int:
        return len(self.time)


def drive(env, policy: Policy, max_steps: int | None = None) -> Trace:
    """Run one episode of ``env`` (a ``tasks`` environment) under ``policy``."""
    ts = env.reset()
    task = env.task
    dt = env.control_timestep()
    rows = {k: [] for k in ("state", "road", "pose", "lateral_acceleration", "action", "cost")}

    def record(obs, cost):
        rows["state"].append(obs["state"])
        rows["road"].append(obs["road"])
        rows["pose"].append(obs["pose"])
        rows["lateral_acceleration"].append(obs["lateral_acceleration"][0])
        rows["cost"].append(cost)

    record(ts.observation, task.cost)
    steps = 0
    while not ts.last() and (max_steps is None or steps < max_steps):
        action = np.asarray(policy(ts.observation), dtype=float)
        rows["action"].append(action)
        ts = env.step(action)
        record(ts.observation, task.cost)
        steps += 1
    rows["action"].append(rows["action"][-1] if rows["action"] else np.zeros(2))
    status = task.status if task.status != "running" else "timeout"
    arrays = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    return Trace(time=dt * np.arange(len(arrays["cost"])), status=status, **arrays)
