"""The tyres' grip, estimated while the car drives: what its accelerations say of it.

On a slippery car (the sweep's tyre friction, ``dhp.evaluate.sweep``) every Magic Formula curve's
peak ``D`` is scaled by the grip and its shape ``B, C, E`` kept, so every tyre force at a given slip
(and the cornering and slip stiffnesses) scales with it. Each control period the surrogate's body
model, at the measured state (sideslip, speed, yaw rate), the wheels' measured angle and the slip
command reaching the car, gives the car's acceleration along and across its path as a line in the
grip, ``intercept + grip * slope`` (the intercept the drag and rolling resistance), and an
accelerometer (``Physics.path_accelerations``) measures it. :class:`GripEstimate` is the
least-squares grip over the periods so far:

* on the straight, from the acceleration along the path alone (the slip that holds the car's speed
  against the drag says how much force the tyres give per slip: the slip-slope method of tyre
  friction estimation); it reads the grip times the car's mass scale, since the drag does not scale
  with the mass (a car 19 % heavier on 0.72 of the grip reads 0.93; docs/ROBUSTNESS.md);
* in a turn (``MIN_LATERAL`` or more across the path, by the accelerometer: the sideslip's noise alone
  gives the model 1 m/s² on a straight), from both: the lateral rows outweigh the straight's, and in
  them the mass drops out (the peaks scale with the load, ``BicycleParams.scaled``) and the CG shift
  nearly so (the axles' loads move, their sum does not).

Each row averages its measurements over the last ``AVERAGED`` periods (against the sideslip's noise,
which would pull a least-squares slope towards zero). The estimate is given once the rows hold
``READY`` (m/s²)² (about half a second of cruising, less in a turn), held inside ``GRIP_RANGE``.
:attr:`GripEstimate.steady` says whether the last period neither turned nor changed speed by
``STEADY`` or more: where the bank's speed law may take a new estimate (``AdaptConfig.grip_speed``)
without asking the tyres for margin they do not have. A gust (a force on the body, not on the tyres)
biases the periods it blows in. The sweep's tyres scale all of a curve with the grip; a real tyre's
slip stiffness follows its peak friction less closely, which is the known limit of slip-slope
methods.
"""

from __future__ import annotations

import collections
from dataclasses import replace

import numpy as np

from dhp.surrogate.bicycle import BicycleParams, body_accelerations

MIN_LATERAL = 1.5  # m/s^2: across the path, by the accelerometer: a turn, whose lateral row counts
READY = 10.0  # (m/s^2)^2: the rows' squared slopes summed before the estimate is given
STEADY = 1.0  # m/s^2: a period below this of speed change and below MIN_LATERAL of turn is steady
AVERAGED = 5  # periods each row's measurements are averaged over: the sideslip's noise, not the turn's
GRIP_RANGE = (0.3, 1.0)  # the estimate is held inside: never more grip than the surrogate's


class GripEstimate:
    """One car's grip, relative to the surrogate ``params``: :meth:`add` every period, :attr:`value`."""

    def __init__(self, params: BicycleParams):
        # the measured wheel angle already holds any steer of the wheels by the drive
        self.params = replace(params, servo=None, drive_steer=0.0, drive_delay=0.0)
        self._half = self.params.scaled(grip=0.5)
        self._ma = 0.0  # the rows' (measured - intercept) * slope, summed
        self._mm = 0.0  # their slope^2, summed
        self._recent = collections.deque(maxlen=AVERAGED)  # the last periods' measurements
        self.steady = False  # the last period neither turned nor changed speed by STEADY or more

    def add(self, R: np.ndarray, wheel_angle: float, slip: float, acceleration: tuple[float, float]) -> None:
        """One period's measurements: the state ``R`` (the task's seven; its sideslip, speed and yaw
        rate are read), the wheels' mean angle (rad), the slip command reaching the car and the
        car's (tangential, normal) acceleration (m/s², ``Physics.path_accelerations``)."""
        self._recent.append([*np.asarray(R, dtype=float)[:3], wheel_angle, slip, *acceleration])
        beta, v, rho, wheel_angle, slip, *acceleration = np.mean(self._recent, axis=0)
        X = np.array([[beta, v, rho, 0.0, 0.0, 0.0]])
        u = np.array([[wheel_angle, slip]])
        # (v_dot, a_n) = intercept + grip * slope: every tyre force scales with the grip
        at_full, at_half = (body_accelerations(p, X, u)[0] for p in (self.params, self._half))
        slope = 2.0 * (at_full - at_half)
        measured = np.asarray(acceleration, dtype=float) - (at_full - slope)
        if not (np.all(np.isfinite(slope)) and np.all(np.isfinite(measured))):
            return
        # a turn by the accelerometer: the sideslip's noise alone gives a_model 1 m/s² on a straight
        turning = abs(float(acceleration[1])) >= MIN_LATERAL
        self.steady = not turning and abs(float(acceleration[0])) < STEADY
        rows = slice(None) if turning else slice(0, 1)
        self._ma += float(measured[rows] @ slope[rows])
        self._mm += float(slope[rows] @ slope[rows])

    @property
    def value(self) -> float | None:
        """The grip estimated so far, inside ``GRIP_RANGE``; None before the rows hold ``READY``."""
        if self._mm < READY:
            return None
        return float(np.clip(self._ma / self._mm, *GRIP_RANGE))
