"""dm_control side of the testbed: the road, the MuJoCo car and the guidance task.

``tasks.load(name, **kwargs)`` returns a ``dm_control.rl.control.Environment``.
Names are the paper's training s-curves (``tasks.TRAINING_CURVES``, ``s_curve_01``
... ``s_curve_10``) and ``"drive"``, which takes any ``track=`` and ``speed=``.
Keyword arguments go to :func:`tasks.driving.make_environment` (``cost``,
``tyres``, ``preview_time``, ``speed_preview_time``, ``init_noise``, ``random``, ...).
"""

from __future__ import annotations

import os

# Rendering must not pick glfw on a machine without a display (it aborts there);
# EGL works headless. Must happen before dm_control is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from tasks.curves import HELD_OUT_ROADS, TRAINING_CURVES, CurveSpec, RoadSpec  # noqa: E402
from tasks.driving import CONTROL_TIMESTEP, Drive, make_environment  # noqa: E402
from tasks.track import Track, s_curve  # noqa: E402

_CURVES = {c.name: c for c in TRAINING_CURVES}
TASK_NAMES = ("drive", *_CURVES)

__all__ = [
    "CONTROL_TIMESTEP", "HELD_OUT_ROADS", "TASK_NAMES", "TRAINING_CURVES", "CurveSpec", "Drive", "RoadSpec",
    "Track", "load",
    "make_environment", "s_curve",
]


def load(name: str = "drive", **kwargs):
    """The environment registered as ``name``; see the module docstring."""
    if name == "drive":
        missing = {"track", "speed"} - kwargs.keys()
        if missing:
            raise ValueError(f"task 'drive' needs track= and speed=, missing {sorted(missing)}")
        return make_environment(**kwargs)
    if name not in _CURVES:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(TASK_NAMES)}")
    for key in ("track", "speed"):
        if key in kwargs:
            raise ValueError(f"task {name!r} fixes its own {key}; use 'drive' to choose one")
    spec = _CURVES[name]
    return make_environment(spec.track, spec.speed, **kwargs)
