"""Magic Formula tyre: slip to force, vectorised over wheels (pure numpy).

Pacejka's "magic formula" (Bakker, Nyborg, Pacejka 1987; Pacejka, *Tire and
Vehicle Dynamics*, 3rd ed., 2012, ch. 4):

    F = D sin(C atan(B x - E (B x - atan(B x))))

with ``x`` the slip angle ``alpha`` (rad) for the lateral force and the slip
ratio ``kappa`` for the longitudinal force. Load dependence: the peak ``D`` is
``mu(Fz) * Fz`` with a friction coefficient that falls with load,
``mu(Fz) = mu0 (1 + load_sensitivity * (Fz - Fz0) / Fz0)``, while ``B, C, E`` are
constant, so the cornering stiffness ``B C D`` grows degressively with load (the
effect that makes load transfer reduce an axle's grip).

Combined slip uses the friction ellipse: if ``(Fx0/Dx)^2 + (Fy0/Dy)^2 > 1`` both
pure-slip forces are scaled by the same factor onto the ellipse.

Default coefficients describe a generic 185/60 R14-class passenger tyre at
``Fz0 = 1594 N`` (a quarter of the 650 kg car): cornering stiffness about
29 kN/rad per wheel (58 kN/rad per axle; the paper's prototype used 60), lateral
peak at about 0.13 rad, longitudinal slip stiffness about 32 kN per unit slip
with its peak near kappa = 0.1. These sit inside the ranges Pacejka (2012,
tables 4.1-4.2 and fig. 4.13) gives for car tyres (C_y ~ 1.3, C_x ~ 1.65,
B C D / Fz ~ 15-20 per rad and per unit slip, E <= 1).

Slip definitions (wheel frame: x forward, y left, both horizontal):

    alpha = -atan2(v_y, max(|v_x|, v_low))
    kappa = (omega r - v_x) / max(|v_x|, v_low)

The floor ``v_low`` (default 5 m/s) is the usual low-speed fix: below it the
tyre acts as a damper on slip velocity with a bounded gain, so the force stays
finite at standstill and the explicit force update stays stable at the 2 ms
physics step; above it (the 15-45 m/s this testbed is for) the definitions are
the textbook ones.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np


@dataclass(frozen=True)
class MagicFormula:
    """Coefficients ``B, C, D, E`` of one force channel (``D`` per unit load at ``Fz0``)."""

    B: float
    C: float
    D: float
    E: float

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"magic formula {f.name} must be finite, got {value}")
        if self.B <= 0:
            raise ValueError(f"magic formula B must be > 0, got {self.B}")
        if not 0 < self.C < 2:
            raise ValueError(f"magic formula C must be in (0, 2), got {self.C}")
        if self.D <= 0:
            raise ValueError(f"magic formula D must be > 0, got {self.D}")
        if self.E > 1:
            raise ValueError(f"magic formula E must be <= 1, got {self.E}")

    def __call__(self, x: np.ndarray, peak: np.ndarray | float = 1.0) -> np.ndarray:
        """Force for slip ``x``; ``peak`` scales ``D`` (e.g. a load in newtons)."""
        bx = self.B * np.asarray(x, dtype=float)
        return peak * self.D * np.sin(self.C * np.arctan(bx - self.E * (bx - np.arctan(bx))))

    def derivative(self, x: np.ndarray, peak: np.ndarray | float = 1.0) -> np.ndarray:
        """dF/dx of :meth:`__call__`."""
        bx = self.B * np.asarray(x, dtype=float)
        phi = bx - self.E * (bx - np.arctan(bx))
        dphi = self.B * (1.0 - self.E + self.E / (1.0 + bx * bx))
        return peak * self.D * np.cos(self.C * np.arctan(phi)) * self.C * dphi / (1.0 + phi * phi)

    @property
    def stiffness(self) -> float:
        """Slope at zero slip per unit peak: ``B C D``."""
        return self.B * self.C * self.D


@dataclass(frozen=True)
class TyreParams:
    """A tyre's Magic Formula set, load dependence, rolling resistance and low-speed floor."""

    lateral: MagicFormula = MagicFormula(B=14.0, C=1.3, D=1.0, E=-1.0)
    longitudinal: MagicFormula = MagicFormula(B=12.0, C=1.65, D=1.0, E=-0.5)
    nominal_load: float = 1594.0  # N, Fz0: a quarter of 650 kg
    load_sensitivity: float = -0.1  # d mu / mu per unit relative load change
    rolling_resistance: float = 0.012  # -, force per unit load opposing rolling
    low_speed: float = 5.0  # m/s, floor on the slip denominators

    def __post_init__(self):
        if not (math.isfinite(self.nominal_load) and self.nominal_load > 0):
            raise ValueError(f"nominal_load must be > 0 N, got {self.nominal_load}")
        if not -0.5 <= self.load_sensitivity <= 0.0:
            raise ValueError(f"load_sensitivity must be in [-0.5, 0], got {self.load_sensitivity}")
        if not 0.0 <= self.rolling_resistance <= 0.05:
            raise ValueError(f"rolling_resistance must be in [0, 0.05], got {self.rolling_resistance}")
        if not 0.1 <= self.low_speed <= 20.0:
            raise ValueError(f"low_speed must be in [0.1, 20] m/s, got {self.low_speed}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TyreParams:
        d = dict(d)
        return cls(
            lateral=MagicFormula(**d.pop("lateral")),
            longitudinal=MagicFormula(**d.pop("longitudinal")),
            **d,
        )

    def peak(self, load: np.ndarray) -> np.ndarray:
        """Peak force ``mu(Fz) Fz`` per unit ``D`` for normal loads ``Fz`` (N, clipped at 0)."""
        return _peak(load, self.nominal_load, self.load_sensitivity)

    def slips(self, v_x: np.ndarray, v_y: np.ndarray, rim_speed: np.ndarray):
        """``(kappa, alpha)`` from hub velocity in the wheel frame and ``omega * r``."""
        return WheelSet.of([self]).slips(v_x, v_y, rim_speed)

    def forces(self, kappa: np.ndarray, alpha: np.ndarray, load: np.ndarray):
        """Combined-slip ``(Fx, Fy)`` in the wheel frame (N), friction ellipse."""
        return WheelSet.of([self]).forces(kappa, alpha, load)


def _peak(load, nominal, sensitivity):
    load = np.maximum(load, 0.0)
    mu = 1.0 + (sensitivity / nominal) * (load - nominal)
    return np.maximum(mu, 0.1) * load


@dataclass(frozen=True)
class WheelSet:
    """Per-wheel coefficients packed for the physics hot path (one column per wheel)."""

    B: np.ndarray  # (2, N): row 0 longitudinal, row 1 lateral
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray
    nominal_load: np.ndarray  # (N,)
    load_sensitivity: np.ndarray
    rolling_resistance: np.ndarray
    low_speed: np.ndarray

    @classmethod
    def of(cls, tyres: list[TyreParams]) -> WheelSet:
        col = lambda ch, name: [getattr(getattr(t, ch), name) for t in tyres]  # noqa: E731
        coef = {n: np.array([col("longitudinal", n), col("lateral", n)]) for n in "BCDE"}
        scalar = {n: np.array([getattr(t, n) for t in tyres], dtype=float)
                  for n in ("nominal_load", "load_sensitivity", "rolling_resistance", "low_speed")}
        return cls(**coef, **scalar)

    def slips(self, v_x, v_y, rim_speed):
        denom = np.maximum(np.abs(v_x), self.low_speed)
        return (rim_speed - v_x) / denom, -np.arctan2(v_y, denom)

    def forces(self, kappa, alpha, load):
        """Combined-slip ``(Fx, Fy)`` per wheel (N).

        Each channel's pure-slip force over its own peak is ``sin(C atan(...))``, so the
        friction-ellipse test ``(Fx0/Dx)^2 + (Fy0/Dy)^2`` needs no division by the load.
        """
        bx = self.B * np.stack(np.broadcast_arrays(kappa, alpha))
        unit = np.sin(self.C * np.arctan(bx - self.E * (bx - np.arctan(bx))))
        scale = np.minimum(1.0, 1.0 / np.sqrt(unit[0] ** 2 + unit[1] ** 2 + 1e-300))
        f = unit * (self.D * (scale * _peak(load, self.nominal_load, self.load_sensitivity)))
        return f[0], f[1]


FRONT = TyreParams()
# The rear tyres are laterally stiffer (B 21 against 14: e.g. wider rear tyres or rear
# toe-in compliance): the car understeers, as production cars are set up to, with a
# characteristic speed near 37 m/s. tasks/car.py documents the understeer gradient.
REAR = TyreParams(lateral=MagicFormula(B=21.0, C=1.3, D=1.0, E=-1.0))
