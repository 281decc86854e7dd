"""dm_control side of the testbed: the road, the MuJoCo car and the guidance task.

``tasks.load(name, **kwargs)`` returns a ``dm_control.rl.control.Environment``.
Names are the registered roads (:mod:`tasks.suite`: the paper's training s-curves
``s_curve_01`` ... ``s_curve_10``, tag ``"training"``, and the held-out roads, tag
``"held_out"``) and ``"drive"``, which takes any ``track=`` and ``speed=``.
Keyword arguments go to :func:`tasks.driving.make_environment` (``cost``,
``tyres``, ``preview_time``, ``speed_preview_time``, ``init_noise``, ``random``, ...).

The MuJoCo side (``Drive``, ``make_environment``) loads on first use, so the light
parts (roads, guidance, costs, the interface) import without MuJoCo.
"""

from __future__ import annotations

import os

# Rendering must not pick glfw on a machine without a display (it aborts there);
# EGL works headless. Must happen before dm_control is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from tasks.curves import HELD_OUT_ROADS, TRAINING_CURVES, CurveSpec, RoadSpec  # noqa: E402
from tasks.interface import ACTION_SPEC, CONTROL_TIMESTEP  # noqa: E402
from tasks.suite import SUITE, TASK_NAMES, load, road, roads, tags_of  # noqa: E402
from tasks.track import Track, s_curve  # noqa: E402

__all__ = [
    "ACTION_SPEC", "CONTROL_TIMESTEP", "HELD_OUT_ROADS", "SUITE", "TASK_NAMES", "TRAINING_CURVES", "CurveSpec",
    "Drive", "RoadSpec", "Track", "load", "make_environment", "road", "roads", "s_curve", "tags_of",
]


def __getattr__(name: str):
    if name in ("Drive", "make_environment"):
        from tasks import driving

        return getattr(driving, name)
    raise AttributeError(f"module 'tasks' has no attribute {name!r}")
