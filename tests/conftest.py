import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tasks.car import TYRE_MODES, Physics  # noqa: E402
from tasks.track import Track  # noqa: E402

LONG_STRAIGHT = Track.from_segments([(6000.0, 0.0)])


@pytest.fixture(scope="module", params=TYRE_MODES)
def physics(request) -> Physics:
    """A car on a long straight, one per tyre mode (every MuJoCo test runs in both)."""
    return Physics.build(LONG_STRAIGHT, tyres=request.param)


def drive_open_loop(physics, seconds, delta=0.0, kappa=None, hold_speed=None, record=None):
    """Step ``physics`` at the 20 ms control period; ``hold_speed`` closes a slip P-loop."""
    out = []
    for _ in range(int(round(seconds / 0.02))):
        k = kappa if hold_speed is None else float(np.clip(0.05 * (hold_speed - physics.speed()), -0.1, 0.1))
        physics.set_command(delta, k if k is not None else 0.0)
        physics.step(10)
        if record is not None:
            out.append(record(physics))
    return np.array(out)
