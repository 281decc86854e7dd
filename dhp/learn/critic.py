"""The TSK critic (section 6): ``lambda = dJ/dR`` with the controller's antecedents.

Its rules fire on ``(rho_hat, v)``, as the controller's steering rules (why not on
``rho_ahead``: ``docs/NOTES.md``); with ``preview`` (not the paper's critic) each consequent also
reads ``rho_ahead``.

Each of the 25 rules has a linear consequent without bias, ``lambda_r = W_r (R / R_scale)``
(``W_r`` is M x M for ``R``'s M components, zero at start: 7, or more where the model has
state beyond the task's, a steering servo's); the output is ``lambda = sum_r w_r lambda_r``.
``R_scale`` divides each component of ``R`` by a typical magnitude, so that speed
(tens of m/s) and angles (hundredths of a radian) weigh alike in the normalised update.

Training is normalised least mean squares towards DHP's target ``lambda*``::

    W_r += lr * (lambda* - lambda) phi_r^T / (|phi|^2 + eps),   phi_r = w_r R / R_scale

summed over the batch (cars on different roads).
"""

from __future__ import annotations

import numpy as np

from dhp import io
from dhp.learn import kernels
from dhp.learn.antecedents import N_RULES, Antecedents
from dhp.surrogate.bicycle import MAX_DRIVE_STATES
from dhp.surrogate.servo import MAX_STATES
from tasks.guidance import RHO_AHEAD, RHO_HAT

R_SCALE = np.array([0.05, 30.0, 0.2, 1.0, 0.1, 5.0, 2.0])  # beta, v, rho, y_e, psi_e, v_e, v_dot
PREVIEW_SCALE = 0.1  # rad/s: rho_ahead's typical size (the speed rules' preview), as an input with ``preview``
SERVO_SCALE = 0.05  # rad: each steering servo state (a wheel angle, a waiting command, a compliance's lag)
# Steering states of other units, by name (dhp.surrogate.servo.Servo.state_names), at their typical size in
# a drive (the tuned controller on s_curve_03/05/10: the rate's peaks 0.14-0.32 rad/s, the lag of rho / v 0.003-0.006)
SERVO_SCALES = {"steer_rate": 0.5, "steer_lag_rho_over_v": 0.005}


def scales(extra_states: int | tuple[str, ...] = 0) -> np.ndarray:
    """``R_SCALE`` for an ``R`` with servo states after the task's seven: their number (each
    ``SERVO_SCALE``) or their names (``SERVO_SCALES`` where named, else ``SERVO_SCALE``)."""
    names = ("",) * extra_states if isinstance(extra_states, int) else tuple(extra_states)
    return np.concatenate([R_SCALE, [SERVO_SCALES.get(name, SERVO_SCALE) for name in names]])


class TSKCritic:
    def __init__(self, antecedents: Antecedents | None = None, r_scale: np.ndarray = R_SCALE, preview: bool = False):
        self.antecedents = antecedents or Antecedents()
        self.r_scale = np.array(r_scale, dtype=float)  # a copy: never the module's R_SCALE itself
        # preview: each consequent also reads the speed rules' look-ahead rho_ahead (W_r is M x M+1), so
        # that lambda on a straight can tell a turn ahead from none (not the paper's critic; off by default)
        self.preview = bool(preview)
        m = len(self.r_scale)
        self.weights = np.zeros((N_RULES, m, m + int(self.preview)))

    def _inputs(self, R: np.ndarray, road: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The consequents' input (N, M_in) and its scales: ``R``, and with ``preview`` rho_ahead."""
        R = np.asarray(R, dtype=float)
        if not self.preview:
            return R, self.r_scale
        return (np.column_stack([R, np.asarray(road, dtype=float)[:, RHO_AHEAD]]),
                np.append(self.r_scale, PREVIEW_SCALE))

    def features(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """``phi`` (N, 25, M_in): firing strength times the scaled input."""
        w, _ = self.antecedents(road[:, RHO_HAT], R[:, 1])
        x, scale = self._inputs(R, road)
        return w[:, :, None] * (x / scale)[:, None, :]

    def _args(self, R, road):
        a = self.antecedents
        x, scale = self._inputs(R, road)
        return (scale, a.rho_c, a.v_c, a.sigma_rho, a.sigma_v, np.ascontiguousarray(x),
                np.ascontiguousarray(np.asarray(road, dtype=float)[:, RHO_HAT]))

    def _check_width(self, R: np.ndarray) -> None:
        if np.shape(R)[-1] != len(self.r_scale):
            raise ValueError(f"this critic takes R of {len(self.r_scale)} components (the task's 7 and the "
                             f"surrogate's servo states), got {np.shape(R)[-1]}")

    def __call__(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """``lambda`` (N, M), compiled (``dhp.learn.kernels``; :meth:`value_reference` in numpy)."""
        self._check_width(R)
        return kernels.critic_value(self.weights, *self._args(R, road))

    def update(self, R: np.ndarray, road: np.ndarray, target: np.ndarray, lr: float,
               eps: float = 1e-3, value: np.ndarray | None = None) -> np.ndarray:
        """One normalised step towards ``target`` (N, M); returns the weight change. ``value``: this
        critic's ``lambda`` at ``(R, road)`` if the caller has it already (else computed). Compiled
        (:meth:`update_reference` in numpy)."""
        self._check_width(R)
        self.weights = np.ascontiguousarray(self.weights, dtype=float)
        args = self._args(R, road)
        lam = kernels.critic_value(self.weights, *args) if value is None else np.ascontiguousarray(value, dtype=float)
        return kernels.critic_update(self.weights, *args, np.ascontiguousarray(target, dtype=float), lam,
                                     float(lr), float(eps))

    def value_reference(self, R: np.ndarray, road: np.ndarray) -> np.ndarray:
        """:meth:`__call__` in numpy."""
        return np.einsum("nrj,rij->ni", self.features(R, road), self.weights)

    def update_reference(self, R: np.ndarray, road: np.ndarray, target: np.ndarray, lr: float,
                         eps: float = 1e-3) -> np.ndarray:
        """:meth:`update` in numpy."""
        phi = self.features(R, road)
        error = target - np.einsum("nrj,rij->ni", phi, self.weights)
        norm = np.sum(phi * phi, axis=(1, 2)) + eps  # (N,)
        delta = lr * np.einsum("ni,nrj->rij", error / norm[:, None], phi)
        self.weights += delta
        return delta

    def to_dict(self) -> dict:
        d = {"r_scale": self.r_scale.tolist(), "weights": self.weights.tolist()}
        return {**d, "preview": True} if self.preview else d  # files without it: the paper's critic

    @classmethod
    def from_dict(cls, d, name: str = "critic", antecedents: Antecedents | None = None) -> TSKCritic:
        """A critic from ``to_dict``'s output; a missing, mistyped or non-finite field, or a
        scale that is not positive, is a ``ValueError`` naming ``name`` and the field."""
        d = io.mapping(d, name)
        for key in ("r_scale", "weights"):
            if key not in d:
                raise ValueError(f"{name} has no {key!r}")
        widest = len(R_SCALE) + MAX_STATES + MAX_DRIVE_STATES  # R with the widest steering path and drive
        if not (isinstance(d["r_scale"], list) and len(R_SCALE) <= len(d["r_scale"]) <= widest):
            raise ValueError(f"{name}.r_scale must be a list of {len(R_SCALE)} to {widest} numbers (one per "
                             f"component of R), got {io.shown(d['r_scale'])}")
        r_scale = io.array(d["r_scale"], f"{name}.r_scale", (len(d["r_scale"]),))
        if not np.all(r_scale > 0):
            raise ValueError(f"{name}.r_scale must be > 0 in every component, got {r_scale.tolist()}")
        preview = d.get("preview", False)
        if not isinstance(preview, bool):
            raise ValueError(f"{name}.preview must be true or false, got {io.shown(preview)}")
        critic = cls(antecedents, r_scale=r_scale, preview=preview)
        critic.weights = io.array(d["weights"], f"{name}.weights", critic.weights.shape)
        return critic
