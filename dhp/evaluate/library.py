"""Which model predicts the car: a library of controllers, each with the surrogate it was tuned on.

Online DHP learns through its surrogate's derivatives, so it cannot bridge a plant the surrogate
does not describe (the ``contact`` tyres, docs/ROBUSTNESS.md: Online DHP). Multiple-model adaptation can: every
model of a library predicts every control period of the drive from MuJoCo's measured state and
the command actually sent, beside the drive's own surrogate, and the controller of the model that
predicts the car best takes over (``AdaptConfig.library``, :func:`dhp.evaluate.adapt.adapt_drive`).
A model's servo states are read from MuJoCo as that model has them (:class:`ServoReading`: its
own dead time's waiting commands and its own compliance lag), so models of different steering
paths are compared on the same measurements.

The score is the mean squared one-step miss over the last ``window`` periods in sideslip, lateral
error and heading error, each in units of the dead zone's width (``AdaptConfig.dead_zone``): the
errors the zone already judges.
"""

from __future__ import annotations

import numpy as np

from dhp.learn.fuzzy import TSKController
from dhp.surrogate.bicycle import Roads, Surrogate, Transition
from dhp.surrogate.servo import COMPLIANCE_STATES

PREDICTED = [0, 3, 4]  # R's beta, y_e, psi_e: the states a model's one-step miss is judged on


class ServoReading:
    """A surrogate's servo states as MuJoCo has them: the steering target, the wheels' mean angle
    (and rate, second order) and the commands still waiting in its dead time (empty without a
    servo); then a compliance's lag, a filter of measured features (the surrogate's own update of
    it, fed the measured state, is exact); then, with ``drive_states`` (a drive delay,
    ``BicycleParams.drive_states``), the last slip command sent (0 before the first)."""

    def __init__(self, servo, drive_states: int = 0):
        self.servo = servo
        self.waiting = np.zeros(0 if servo is None else servo.dead_time)  # the commands sent, newest first
        self.lag = None  # a compliance's lag: at rest at the first state, then the model's
        self.slip = np.zeros(drive_states)  # the last slip command sent

    def read(self, physics, measured: np.ndarray) -> np.ndarray:
        """The servo's states now (``measured``: the task's state, for a compliance's first lag)."""
        servo = self.servo
        if servo is None:
            return np.zeros(0)
        rate = [float(np.mean(physics.steering_rates()))] if servo.order == 2 else []
        state = [[physics.steer_target(), float(np.mean(physics.steering_angles())), *rate], self.waiting]
        if servo.compliance is not None:
            if self.lag is None:
                self.lag = servo.rest(1, state[0][1], body=measured[None, :3])[0, -COMPLIANCE_STATES:]
            state.append(self.lag)
        return np.concatenate([*state, self.slip])

    def sent(self, u: np.ndarray, model_X: np.ndarray) -> None:
        """A period begins with the action ``u`` (2,): its steering command joins the waiting ones,
        its slip is the drive's last, and the lag follows the model's step (``model_X``, (1, width),
        the model's next state from this reading)."""
        if len(self.waiting):
            self.waiting = np.concatenate([[u[0]], self.waiting[:-1]])
        if self.lag is not None:
            end = model_X.shape[1] - len(self.slip)
            self.lag = model_X[0, end - COMPLIANCE_STATES:end].copy()
        if len(self.slip):
            self.slip = np.array([float(u[1])])


def frenet(body: list[float], servo_state: np.ndarray) -> np.ndarray:
    """A surrogate's ``X`` (1, width) from the measured body ``[beta, v, rho, s, y_e, psi_e]`` and
    its servo's states (the applied angle is the wheels' now)."""
    return np.array([body + ([servo_state[1], *servo_state] if len(servo_state) else [])])


def predict_one(model: Surrogate, reading: ServoReading, physics, measured: np.ndarray, body: list[float],
                u: np.ndarray) -> Transition:
    """One model's period from a measured state (``body`` as :func:`frenet` takes it; the servo's
    states read from ``physics`` as ``reading`` has them, ``measured`` the task's state for a
    compliance's first lag) under the command ``u`` (1, 2); the reading follows the period."""
    step = model.step(frenet(body, reading.read(physics, measured)), u)
    reading.sent(u[0], step.X)
    return step


class ModelLibrary:
    """The library's models predicting one drive (see the module docstring): ``controllers`` by
    name, each model its controller's surrogate on the drive's road."""

    def __init__(self, controllers: dict[str, TSKController], track, speed: float, previews: dict,
                 scale: tuple[float, float, float], window: int):
        self.controllers = controllers
        self.models = {name: Surrogate(c.surrogate_params(), Roads([track]), v_hat=speed, **previews)
                       for name, c in controllers.items()}
        self.readings = {name: ServoReading(m.servo, m.params.drive_states) for name, m in self.models.items()}
        self.scale, self.window = np.asarray(scale, dtype=float), window
        self.misses = {name: [] for name in controllers}
        self._predicted = {}

    def predict(self, physics, measured: np.ndarray, body: list[float], u: np.ndarray) -> None:
        """Before a period: each model's next state from the measured one under the command ``u``."""
        for name, model in self.models.items():
            self._predicted[name] = predict_one(model, self.readings[name], physics, measured, body, u).R[0, PREDICTED]

    def measured(self, R_after: np.ndarray) -> None:
        """After the period: each model's miss of the measured next state ``R_after`` (M,)."""
        for name, predicted in self._predicted.items():
            self.misses[name] = (self.misses[name] + [predicted - R_after[PREDICTED]])[-self.window:]

    def scores(self) -> dict[str, float]:
        """Each model's :func:`score` over the last window."""
        return {name: score(m, self.scale) for name, m in self.misses.items()}

    def best(self) -> tuple[str, float]:
        """The model that predicts the car best now, and its score."""
        scores = self.scores()
        name = min(scores, key=scores.get)
        return name, scores[name]


def score(misses: list[np.ndarray], scale) -> float:
    """One-step misses (each ``PREDICTED`` long) as one number: their mean square in units of
    ``scale`` (the dead zone's widths); infinite for none."""
    if not misses:
        return float("inf")
    return float(np.mean(np.square(np.asarray(misses) / np.asarray(scale, dtype=float))))
