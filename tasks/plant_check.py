"""Steady-state characterisation of the MuJoCo car: the plant checked against its tyres.

A cornering sweep holds each speed with a slip P-law and each steering angle
until the car settles, then reads the lateral acceleration, the slip angles and
loads of the four wheels, and the axle lateral forces *inferred from the motion*
(steady state: ``F_f cos(delta) + F_r = m a_y`` and ``l_f F_f cos(delta) = l_b F_r``).
Those are compared with the configured Magic Formula at the measured slip angles
and loads: the check that the forces are applied in the right frames, with the
right moments, and that nothing is counted twice.

The understeer gradient is the slope of ``delta - l / R`` against ``a_y`` in the
linear range; the single-track prediction is ``K_us = m/l (l_b/C_f - l_f/C_r)``
with the axle cornering stiffnesses ``C = 2 B C D mu(Fz0) Fz0`` of the tyres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.car import Physics
from tasks.driver import SpeedHold
from tasks.track import Track

G = 9.81
_HOLD = SpeedHold()


@dataclass(frozen=True)
class SweepPoint:
    speed: float
    delta: float
    lat_acc: float  # m/s^2, v * rho at steady state
    yaw_rate: float
    alpha: np.ndarray  # (4,) slip angles fl fr rl rr, rad
    load: np.ndarray  # (4,) N
    tyre_fy: np.ndarray  # (4,) lateral tyre force applied, N
    axle_force: np.ndarray  # (2,) front, rear lateral force inferred from the motion, N


def _settle(physics: Physics, speed: float, delta: float, seconds: float) -> None:
    for _ in range(int(round(seconds / 0.02))):
        physics.set_command(delta, _HOLD(speed, physics.speed()))
        physics.step(10)


DEFAULT_LAT_TARGETS = tuple(np.linspace(0.5, 9.0, 10))  # m/s^2


def cornering_sweep(speeds=(20.0, 30.0, 40.0), lat_targets=DEFAULT_LAT_TARGETS,
                    tyres: str = "magic_formula", settle: float = 6.0, vehicle="paper") -> list[SweepPoint]:
    """Steady cornering at each speed for steering angles that ask for ``lat_targets`` m/s^2
    (kinematically, ``delta = l a / v^2``; the car's own understeer asks for more)."""
    physics = Physics.build(Track.from_segments([(8000.0, 0.0)]), tyres=tyres, vehicle=vehicle)
    m, l_f, base = physics.total_mass, physics.l_front, physics.wheelbase
    l_b = base - l_f
    points = []
    for v in speeds:
        for a in lat_targets:
            delta = 1.4 * base * a / v ** 2
            with physics.reset_context():
                physics.place(0.0, 0.0, 0.0, v)
            _settle(physics, v, delta, settle)
            lat = physics.speed() * physics.yaw_rate()
            f_rear = m * lat * l_f / base
            f_front = m * lat * l_b / (base * np.cos(delta))
            points.append(SweepPoint(v, delta, lat, physics.yaw_rate(), physics.slip_angles(),
                                     physics.wheel_loads(), physics.tyre_forces[1].copy(),
                                     np.array([f_front, f_rear])))
    return points


def expected_axle_force(physics_front, physics_rear, point: SweepPoint) -> np.ndarray:
    """Front and rear axle lateral force the configured tyres give at the measured slips and loads."""
    out = []
    for tyre, wheels in ((physics_front, [0, 1]), (physics_rear, [2, 3])):
        out.append(sum(float(tyre.lateral(point.alpha[i], tyre.peak(point.load[i]))) for i in wheels))
    return np.array(out)


def understeer_gradient(points: list[SweepPoint], wheelbase: float, max_lat: float = 3.0) -> float:
    """Slope of ``delta - l rho / v`` against ``a_y`` over the linear range, rad s^2/m."""
    rows = [(p.lat_acc, p.delta - wheelbase * p.yaw_rate / p.speed) for p in points if abs(p.lat_acc) <= max_lat]
    a, e = np.array(rows).T
    return float(np.sum(a * e) / np.sum(a * a))


def predicted_understeer_gradient(front, rear, mass: float, l_f: float, l_b: float) -> float:
    c_f = 2 * front.lateral.stiffness * front.peak(front.nominal_load)
    c_r = 2 * rear.lateral.stiffness * rear.peak(rear.nominal_load)
    return mass / (l_f + l_b) * (l_b / c_f - l_f / c_r)
