"""The paper's costs as the task reports them."""

import numpy as np
import pytest

from tasks.cost import primary_cost, reward_from_cost


def _state(y_e=0.0, psi_e=0.0, v_e=0.0, v_dot=0.0, v=30.0):
    return np.array([0.01, v, 0.1, y_e, psi_e, v_e, v_dot])


def test_u1_weights_each_term_as_the_paper():
    assert primary_cost("U1", _state(y_e=2.0), 0.0) == pytest.approx(4.0)
    assert primary_cost("U1", _state(psi_e=0.1), 0.0) == pytest.approx(13 * 0.01)
    assert primary_cost("U1", _state(v_e=2.0), 0.0) == pytest.approx(4.0 / 20)
    assert primary_cost("U1", _state(v_dot=3.0), 0.0) == pytest.approx(9.0 / 20)


def test_u2_adds_the_lateral_acceleration_penalty_above_the_limit_only():
    below = _state(v=30.0)
    assert primary_cost("U2", below, 0.1) == primary_cost("U1", below, 0.1)  # 3 m/s^2 asked
    above = _state(v=30.0)
    # 0.2 rad/s at 30 m/s asks for 6 m/s^2: 1.5 over the limit.
    assert primary_cost("U2", above, 0.2) - primary_cost("U1", above, 0.2) == pytest.approx(5 * 1.5 ** 2)
    assert primary_cost("U2", above, -0.2) == primary_cost("U2", above, 0.2)  # left and right alike


def test_cost_is_vectorised_and_reward_is_monotone_in_unit_range():
    R = np.stack([_state(y_e=y) for y in (0.0, 0.5, 1.0)])
    u = primary_cost("U2", R, np.zeros(3))
    assert u.shape == (3,) and np.all(np.diff(u) > 0)
    r = reward_from_cost(u)
    assert r[0] == 1.0 and np.all(np.diff(r) < 0) and np.all((r > 0) & (r <= 1))


def test_unknown_cost_is_refused():
    with pytest.raises(ValueError, match="U3"):
        primary_cost("U3", _state(), 0.0)


def test_u2_steady_speed_is_v_hat_below_the_limit_and_the_u2_minimiser_above():
    from tasks.cost import u2_steady_speed

    assert u2_steady_speed(0.01, 20.0) == 20.0  # 4 m/s^2 asked: no reason to slow
    k, v_hat = 1 / 175.0, 35.0  # 7 m/s^2 asked
    v = u2_steady_speed(-k, v_hat)  # left and right alike
    grid = np.linspace(20.0, v_hat, 150001)
    R = np.stack([np.full_like(grid, 0.01), grid, np.full_like(grid, 0.1), 0 * grid, 0 * grid, grid - v_hat,
                  0 * grid], axis=-1)
    brute = grid[np.argmin(primary_cost("U2", R, grid * k))]  # rho = v k: the asked v^2 k
    assert v == pytest.approx(brute, abs=2e-4)
    assert 4.5 < v * v * k < v_hat * v_hat * k  # slows, but not to the limit itself


def test_u2_steady_lateral_acceleration_is_within_the_tolerance_on_every_road():
    """The 4.7 m/s^2 goal is reachable in steady state by an exact U2 optimiser on every
    road: if a road or the cost changed so that it is not, the goal would be unattainable."""
    from tasks.cost import u2_steady_speed
    from tasks.curves import HELD_OUT_ROADS, TRAINING_CURVES

    roads = [(1 / c.radius, c.speed) for c in TRAINING_CURVES]
    roads += [(np.abs(r.track.curvatures).max(), r.speed) for r in HELD_OUT_ROADS]
    levels = [u2_steady_speed(k, v) ** 2 * k for k, v in roads]
    assert max(levels) <= 4.7
    assert sum(a > 4.5 for a in levels) >= 3  # and some roads ask U2 to slow down


def test_u2_steady_speed_rejects_bad_input():
    from tasks.cost import u2_steady_speed

    with pytest.raises(ValueError, match="v_hat"):
        u2_steady_speed(0.01, 0.0)
    with pytest.raises(ValueError, match="nan"):
        u2_steady_speed(float("nan"), 30.0)


@pytest.mark.parametrize("name", ["U1", "U2"])
def test_one_state_as_floats_costs_what_the_vectorised_cost_says(name):
    """The task's per-step path (a tuple of floats, plain Python) against the numpy one."""
    rng = np.random.default_rng(3)
    R = rng.normal(size=(500, 7)) * [0.05, 10.0, 0.3, 1.0, 0.1, 3.0, 2.0] + [0, 30.0, 0, 0, 0, 0, 0]
    rho = rng.normal(size=500) * 0.3
    vectorised = primary_cost(name, R, rho)
    one = [primary_cost(name, tuple(float(x) for x in r), float(p)) for r, p in zip(R, rho)]
    assert all(isinstance(u, float) for u in one)
    np.testing.assert_allclose(one, vectorised, rtol=1e-12, atol=0)
    if name == "U2":
        assert np.sum(np.abs(rho * R[:, 1]) > 4.5) > 100  # the penalty is met often
