"""A state observer between a car's sensors and its controller: the surrogate predicts, the sensors correct.

The sweep's sensor noise (``dhp.evaluate.sweep.SENSOR_NOISE``, up to 5 cm on ``y_e`` and 5 mrad on
``psi_e``) reaches the steering command through the controller's gains as about 15 mrad of white
noise per period at the sweep's largest noise, a commanded rate of about 1 rad/s: the servo's slew
limit. Read raw, the noise holds the slew at its limit, and behind one or two periods of steering
delay the loop that holds without either one falls into a growing oscillation (docs/ROBUSTNESS.md,
"Below 3 periods the sensor noise tips the frozen loop into the slew limit").

:class:`Observer` is a fixed-gain predictor-corrector (a steady-state Kalman filter with one gain
for every state): each period the surrogate predicts the next ``R`` from the last estimate, the
wheels' measured angle (a steering-angle sensor: :class:`~dhp.evaluate.library.ServoReading`) and
the command sent; the estimate is the prediction plus ``gain`` times the innovation (the
measurement minus the prediction). ``gain`` 1 is the raw measurement; smaller trusts the model
more. The first measurement is taken as it is. Where an adapting drive switches to a bank's
controller on the car's measured steering dead time (``dhp.evaluate.adapt``), the observer's model
takes that dead time too (:meth:`with_dead_time`): a model that turns the wheels periods before the
car does lags the estimate behind the car. (A drive that measures a shorter dead time goes back to
the offline controller, and keeps the observer the frozen drive has.)
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dhp.evaluate.library import ServoReading, predict_one
from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate
from dhp.surrogate.servo import MAX_DEAD_TIME

STATES = 7  # the task's R: beta, v, rho, y_e, psi_e, v_e, v_dot


def check_gain(gain) -> float:
    """``gain``, if it is an observer gain in (0, 1], else a ValueError naming it."""
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not 0.0 < gain <= 1.0:
        raise ValueError(f"observer gain must be a number in (0, 1] (1: the raw measurement), got {gain!r}")
    return float(gain)


def described(gain: float | None) -> str:
    """How a sweep's outputs (its printed line, figure and recording) say that every drive went
    through an observer of ``gain``; "" for none."""
    return "" if gain is None else f"every drive through a state observer of gain {gain:g}"


class Observer:
    """One car's estimate of ``R`` (see the module docstring): :meth:`estimate` at every measurement,
    :meth:`sent` with every command."""

    def __init__(self, params: BicycleParams, track, speed: float, previews: dict, gain: float):
        self.gain = check_gain(gain)
        self._road = (track, speed, previews)
        self.sur = Surrogate(params, Roads([track]), v_hat=speed, **previews)
        self.reading = ServoReading(params.servo, params.drive_states)
        self.predicted = None  # the surrogate's R (7,) for the coming measurement
        self.innovation = np.zeros(STATES)  # the last measurement minus its prediction
        self.commands = np.zeros(MAX_DEAD_TIME)  # the last steering commands sent, newest first
        self._last = None  # the last estimate, its body [beta, v, rho, s, y_e, psi_e] and the car's physics

    def with_dead_time(self, dead_time: int) -> Observer:
        """This observer with its model's steering dead time ``dead_time`` periods (a measured one): the
        commands sent in the last ``dead_time`` periods waiting in its servo, as they wait in the car;
        the rest (the coming prediction, the servo's other states) carried over."""
        params = self.sur.params
        if params.servo is None:
            raise ValueError("an observer's dead time is its surrogate's servo's: this surrogate has none")
        if not (isinstance(dead_time, int) and 0 <= dead_time <= MAX_DEAD_TIME):
            raise ValueError(f"dead_time must be an integer number of periods in [0, {MAX_DEAD_TIME}], "
                             f"got {dead_time!r}")
        out = Observer(replace(params, servo=replace(params.servo, dead_time=dead_time)), *self._road, self.gain)
        out.predicted, out.innovation, out.commands = self.predicted, self.innovation, self.commands.copy()
        out.reading.lag, out.reading.slip = self.reading.lag, self.reading.slip
        out.reading.waiting = self.commands[:dead_time].copy()
        out._last = self._last
        return out

    def estimate(self, measured: np.ndarray, progress: float, physics) -> np.ndarray:
        """The estimate (7,) of ``R`` from its measurement ``measured`` (7,), the car's progress along
        the road (m) and its ``physics`` (the wheels' measured angle)."""
        measured = np.asarray(measured, dtype=float)
        if self.predicted is None:
            R = measured.copy()
        else:
            self.innovation = measured - self.predicted
            R = self.predicted + self.gain * self.innovation
        self._last = (R, [R[0], R[1], R[2], float(progress), R[3], R[4]], physics)
        return R

    def sent(self, u: np.ndarray) -> None:
        """The command ``u`` (2,) sent after the last estimate: the surrogate predicts the next ``R``."""
        if self._last is None:
            raise RuntimeError("Observer.sent before the first estimate")
        R, body, physics = self._last
        u = np.asarray(u, dtype=float)
        model = predict_one(self.sur, self.reading, physics, R, body, u[None])
        self.commands = np.concatenate([[u[0]], self.commands[:-1]])
        self.predicted = model.R[0, :STATES].copy()
