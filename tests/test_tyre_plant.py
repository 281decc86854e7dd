"""The Magic Formula mode against its own tyre curves: forces inferred from the car's motion."""

import numpy as np
import pytest

from tasks.car import DRAG_COEFFICIENT, Physics
from tasks.plant_check import cornering_sweep, expected_axle_force, predicted_understeer_gradient, understeer_gradient
from tasks.track import Track
from tasks.tyre import FRONT, REAR


@pytest.fixture(scope="module")
def sweep():
    return cornering_sweep(speeds=(20.0, 40.0), lat_targets=np.array([0.5, 1.5, 3.0, 5.0, 7.0]), settle=5.0)


def test_axle_force_against_slip_angle_follows_the_configured_curve(sweep):
    for p in sweep:
        ratio = p.axle_force / expected_axle_force(FRONT, REAR, p)
        assert np.all(np.abs(ratio - 1.0) < 0.10), (p.speed, p.lat_acc, ratio)


def test_cornering_stiffness_does_not_depend_on_speed_beyond_load_transfer(sweep):
    def stiffness(speed, axle):
        pts = [p for p in sweep if p.speed == speed and p.lat_acc < 3.5]
        wheels = [0, 1] if axle == 0 else [2, 3]
        alpha = np.array([np.mean(p.alpha[wheels]) for p in pts])
        load = np.array([np.sum(p.load[wheels]) for p in pts])
        force = np.array([p.axle_force[axle] for p in pts]) / load  # per unit load
        return float(np.sum(alpha * force) / np.sum(alpha * alpha))

    for axle in (0, 1):
        slow, fast = stiffness(20.0, axle), stiffness(40.0, axle)
        assert fast == pytest.approx(slow, rel=0.10)
        # tens of kN/rad per axle, as a real tyre (MuJoCo's contact friction gives ~330 kN/rad)
        assert 30e3 < slow * 3188.0 < 150e3


def test_understeer_gradient_matches_the_single_track_prediction(sweep):
    # 15 %: the single-track formula ignores the yaw moment of unequal front traction
    # under lateral load transfer and the drag-induced pitch load transfer.
    measured = understeer_gradient(sweep, 2.5)
    predicted = predicted_understeer_gradient(FRONT, REAR, 650.0, 1.25, 1.25)
    assert measured > 0
    assert measured == pytest.approx(predicted, rel=0.15)


@pytest.mark.parametrize("kappa", [-0.15, -0.08, -0.03, 0.03, 0.08, 0.15])
def test_longitudinal_force_against_slip_ratio_follows_the_configured_curve(kappa):
    physics = Physics.build(Track.from_segments([(3000.0, 0.0)]))
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 30.0)
    for _ in range(15):  # 0.3 s for the servos and the pitch to settle
        physics.set_command(0.0, kappa)
        physics.step(10)
    v0, loads = physics.speed(), []
    for _ in range(10):
        physics.step(10)
        loads.append(physics.wheel_loads())
    v1 = physics.speed()
    v = 0.5 * (v0 + v1)
    load = np.mean(loads, axis=0)
    # m dv/dt = F_front - drag - rolling resistance (rear wheels roll free)
    measured = 650.0 * (v1 - v0) / 0.2 + DRAG_COEFFICIENT * v * v + FRONT.rolling_resistance * load.sum()
    expected = sum(float(FRONT.longitudinal(kappa, FRONT.peak(load[i]))) for i in (0, 1))
    assert measured == pytest.approx(expected, rel=0.10)
