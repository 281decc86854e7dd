"""The Magic Formula tyre law on its own (no MuJoCo)."""

import math

import numpy as np
import pytest

from tasks.tyre import FRONT, REAR, MagicFormula, TyreParams, WheelSet


def test_derivative_matches_finite_differences():
    mf = FRONT.lateral
    x = np.linspace(-0.5, 0.5, 41)
    h = 1e-6
    fd = (mf(x + h, 1500.0) - mf(x - h, 1500.0)) / (2 * h)
    np.testing.assert_allclose(mf.derivative(x, 1500.0), fd, rtol=1e-6, atol=1e-3)


def test_slope_at_zero_is_bcd_and_the_peak_is_d():
    mf = MagicFormula(B=10.0, C=1.3, D=0.9, E=-0.5)
    assert mf.derivative(0.0) == pytest.approx(10.0 * 1.3 * 0.9)
    x = np.linspace(0, 1.0, 20001)
    assert mf(x).max() == pytest.approx(0.9, rel=1e-6)


def test_default_tyre_is_a_plausible_passenger_tyre():
    # Cornering stiffness per wheel at nominal load: tens of kN/rad, and a lateral
    # peak near 0.1 rad (the paper's Figure 2 shape).
    fz = FRONT.nominal_load
    c_alpha = FRONT.lateral.stiffness * FRONT.peak(fz)
    assert 15e3 < c_alpha < 40e3
    x = np.linspace(0, 0.5, 5001)
    peak_at = x[np.argmax(FRONT.lateral(x))]
    assert 0.08 < peak_at < 0.2
    assert x[np.argmax(FRONT.longitudinal(x))] == pytest.approx(0.1, abs=0.03)
    assert REAR.lateral.stiffness > FRONT.lateral.stiffness  # the car understeers


def test_load_sensitivity_is_degressive():
    loads = np.array([800.0, 1594.0, 3200.0])
    mu = FRONT.peak(loads) / loads
    assert mu[0] > mu[1] > mu[2]
    assert mu[1] == pytest.approx(1.0)


def test_friction_ellipse_bounds_combined_force():
    kappa, alpha = np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-0.6, 0.6, 41))
    load = np.full(kappa.shape, 2000.0)
    fx, fy = FRONT.forces(kappa.ravel(), alpha.ravel(), load.ravel())
    peak = FRONT.peak(2000.0)
    usage = (fx / peak) ** 2 + (fy / peak) ** 2
    assert usage.max() <= 1.0 + 1e-12
    # Pure slip is untouched by the ellipse.
    fx0, fy0 = FRONT.forces(np.array([0.05]), np.array([0.0]), np.array([2000.0]))
    assert fx0[0] == pytest.approx(FRONT.longitudinal(0.05, peak)) and fy0[0] == 0.0


def test_slips_are_finite_at_standstill_and_textbook_at_speed():
    kappa, alpha = FRONT.slips(np.array([0.0, 30.0]), np.array([0.0, 30.0 * math.tan(-0.05)]),
                               np.array([0.0, 31.5]))
    assert np.all(np.isfinite(kappa)) and np.all(np.isfinite(alpha))
    assert kappa[1] == pytest.approx(0.05) and alpha[1] == pytest.approx(0.05)


def test_wheelset_packs_per_wheel_coefficients():
    ws = WheelSet.of([FRONT, REAR])
    fx, fy = ws.forces(np.zeros(2), np.full(2, 0.02), np.full(2, 1594.0))
    assert fy[1] > fy[0] > 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(B=-1.0, C=1.3, D=1.0, E=0.0), "B"),
    (dict(B=10.0, C=2.5, D=1.0, E=0.0), "C"),
    (dict(B=10.0, C=1.3, D=0.0, E=0.0), "D"),
    (dict(B=10.0, C=1.3, D=1.0, E=1.5), "E"),
    (dict(B=float("nan"), C=1.3, D=1.0, E=0.0), "B"),
])
def test_bad_coefficients_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MagicFormula(**kwargs)


def test_bad_tyre_params_are_refused_and_json_round_trips():
    with pytest.raises(ValueError, match="nominal_load"):
        TyreParams(nominal_load=0.0)
    with pytest.raises(ValueError, match="low_speed"):
        TyreParams(low_speed=0.0)
    assert TyreParams.from_dict(REAR.to_dict()) == REAR
