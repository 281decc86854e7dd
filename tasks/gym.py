"""Gymnasium access to every registered task, through shimmy's dm_control compatibility wrapper.

    import gymnasium, tasks.gym
    env = gymnasium.make("dhpcar/s_curve_09-v0", cost="U2")   # keyword arguments go to tasks.load

Importing this module registers one id per road of ``tasks.SUITE`` (``dhpcar/<road>-v0``);
``dhpcar/drive-v0`` takes ``track=`` and ``speed=``. Observations are shimmy's: a dict of
the task's arrays (``state``, ``road``, ``pose``, ``lateral_acceleration``, ``progress``);
the action is the task's ``[delta_f, kappa]`` box. Needs the ``gym`` extra
(``pip install "dhp-car[gym]"``: gymnasium, shimmy, imageio).
"""

from __future__ import annotations

import gymnasium
from shimmy import DmControlCompatibilityV0

import tasks

NAMESPACE = "dhpcar"


def make(name: str = "drive", render_mode: str | None = None, **kwargs) -> gymnasium.Env:
    """The task ``name`` (keyword arguments as ``tasks.load``) as a Gymnasium environment."""
    return DmControlCompatibilityV0(tasks.load(name, **kwargs), render_mode=render_mode)


def env_id(name: str) -> str:
    return f"{NAMESPACE}/{name}-v0"


def register() -> list[str]:
    """Register every task with Gymnasium (again is harmless); returns the ids."""
    ids = []
    for name in tasks.TASK_NAMES:
        if env_id(name) not in gymnasium.registry:
            gymnasium.register(id=env_id(name), entry_point="tasks.gym:make", kwargs={"name": name},
                               disable_env_checker=True)  # the wrapper is checked in the tests instead
        ids.append(env_id(name))
    return ids


IDS = register()
