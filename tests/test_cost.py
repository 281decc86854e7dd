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
