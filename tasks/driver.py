"""A simple speed-holding driver for open-loop manoeuvres and plant checks (not a controller under test)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SpeedHold:
    """Front slip that holds a target speed: ``clip(bias + gain (target - v), -limit, limit)``.

    ``bias`` is about the slip that balances drag and rolling resistance; ``gain`` is slip per m/s.
    """

    gain: float = 0.05  # 1 / (m/s)
    bias: float = 0.01  # slip
    limit: float = 0.1  # slip

    def __call__(self, target: float, speed: float) -> float:
        return float(np.clip(self.bias + self.gain * (target - speed), -self.limit, self.limit))
