"""The ``"u2"`` speed law (``TuneConfig.speed_law``): the speed rules' error measured from U2's speed
for the turn ahead, the gentle rule rows' slip biases held at the steady slip and left alone by DHP."""

import json

import numpy as np
import pytest
from test_dhp_parts import _batch, _controller, _fd_wrt_state

from dhp.learn.cost import PaperCost
from dhp.learn.critic import TSKCritic
from dhp.learn.fuzzy import TSKController
from dhp.learn.train import DHPConfig, dhp_step
from dhp.learn.tune import TuneConfig, initial_controller, make_surrogate, with_speed_law
from dhp.surrogate.bicycle import BicycleParams, steady_turn
from tasks.cost import u2_steady_speed, u2_steady_speeds


def _u2(ctrl: TSKController) -> TSKController:
    return with_speed_law(ctrl, BicycleParams(), "u2")


def test_the_speed_error_is_measured_from_u2s_speed_for_the_turn_ahead():
    ctrl = _u2(TSKController())
    rule = 12  # rho_hat 0, 30 m/s: its slip bias is fixed; give its error gain a value to read the regressor by
    ctrl.gains[:, 4] = 0.0
    ctrl.gains[rule, 4] = -0.01
    v, v_hat = 30.0, 32.0
    R = np.array([[0.0, v, 0.0, 0.0, 0.0, v - v_hat, 0.0]] * 3)
    k_sharp = np.array([0.0, 0.004, 0.01])  # a straight, a turn asking 3.6 m/s² at 30 m/s, one asking 9
    road = np.column_stack([np.zeros(3), np.zeros(3), np.full(3, v_hat), np.zeros(3), v * k_sharp])
    _, _, phi = ctrl.forward(R, road)
    error = phi[:, 1, rule, 1] / phi[:, 1, rule, 0]  # the speed regressor: firing x error over firing
    v_ref = np.array([v_hat, v_hat, u2_steady_speed(0.01, v_hat)])
    assert np.sqrt(4.5 / 0.01) < v_ref[2] < v_hat  # U2's optimum in the sharp turn: above its threshold's speed
    np.testing.assert_allclose(error, v - v_ref, rtol=1e-12)
    paper = TSKController(ctrl.gains.copy())  # the same gains, the paper's speed law: the error from the target
    np.testing.assert_allclose(paper.forward(R, road)[2][:, 1, rule, 1] / phi[:, 1, rule, 0], v - v_hat)


def test_u2_steady_speeds_are_the_scalar_optimum_elementwise():
    k = np.array([0.0, -0.002, 0.004, 0.01, -0.02, 0.05, 0.2])
    v_hat = np.array([30.0, 40.0, 36.0, 32.0, 25.0, 40.0, 20.0])
    expected = [u2_steady_speed(kk, vv) for kk, vv in zip(k, v_hat)]
    np.testing.assert_allclose(u2_steady_speeds(k, v_hat), expected, rtol=1e-10)
    np.testing.assert_array_equal(u2_steady_speeds(np.zeros(3), 30.0), 30.0)


def test_one_element_takes_the_float_path_equal_to_the_bit_in_every_shape():
    """A MuJoCo drive asks ``u2_steady_speeds`` one element a step: the Python-float iteration it goes
    through gives the array iteration's result to the bit (straights, turns either way, turns too sharp
    for the target, NaN passed through), in the shape it was given; a batch stays within 1e-12 of it."""
    from tasks.cost import _u2_steady_speeds_newton

    rng = np.random.default_rng(7)
    k = np.concatenate([[0.0, -0.0, 1e-9, 0.02, -0.02, np.nan], rng.uniform(-0.03, 0.03, 300)])
    v_hat = np.concatenate([[30.0, 20.0, 40.0, 40.0, 22.0, 30.0], rng.uniform(15.0, 45.0, 300)])
    one = np.array([u2_steady_speeds(np.array([ki]), np.array([vi]))[0] for ki, vi in zip(k, v_hat)])
    arrays = np.array([_u2_steady_speeds_newton(np.abs(np.array([ki])), np.array([vi]))[0]
                       for ki, vi in zip(k, v_hat)])
    np.testing.assert_array_equal(one, arrays)
    assert np.sum(one < v_hat - 1e-6) > 100  # most of the turns slow: the iteration ran
    np.testing.assert_allclose(u2_steady_speeds(k, v_hat), one, rtol=0, atol=1e-12)
    for shape in ((), (1,), (1, 1)):
        out = u2_steady_speeds(np.full(shape, 0.02), np.full(shape, 40.0))
        assert out.shape == shape and out.item() == one[3]


def test_u2_derivatives_match_finite_differences_and_the_numpy_reference():
    ctrl = _u2(_controller())
    R, road = _batch()
    u, du_dR, phi = ctrl.forward(R, road)
    for j, fd in enumerate(_fd_wrt_state(lambda r, rd: ctrl.forward(r, rd)[0], R, road)):
        np.testing.assert_allclose(du_dR[:, :, j], fd, rtol=1e-6, atol=1e-8)
    ref = ctrl.forward_reference(R, road)
    for a, b in zip((u, du_dR, phi), ref):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    paper_u = TSKController(ctrl.gains.copy()).forward(R, road)[0]
    assert np.abs(paper_u[:, 1] - u[:, 1]).max() > 1e-3  # the reference moved the speed output somewhere


def test_the_gentle_rows_hold_the_steady_slip_and_dhp_leaves_them_alone():
    p = BicycleParams()
    ctrl = initial_controller(p, "paper", "u2")
    a = ctrl.antecedents
    gentle = a.rho_c <= 0.1 + 1e-12
    assert ctrl.fixed_gains[:, 3].tolist() == gentle.tolist() and not ctrl.fixed_gains[:, [0, 1, 2, 4, 5]].any()
    for r in np.flatnonzero(gentle)[[0, 7, 19]]:
        assert ctrl.gains[r, 3] == pytest.approx(steady_turn(p, max(a.rho_c[r], 0.0), a.v_c[r])[1], rel=1e-12)
    sur = make_surrogate(p)
    X = sur.start(y_e=0.3, psi_e=0.02)
    X[:, 1] -= 3.0  # below the target: the speed rules' gradient is not zero
    critic = TSKCritic()
    critic.weights = np.random.default_rng(0).normal(0, 0.1, critic.weights.shape)
    before = ctrl.gains.copy()
    paper = initial_controller(p)
    paper.gains[:] = before
    u = np.zeros((len(X), 2))
    dhp_step(ctrl, critic, PaperCost("U2"), sur, X, u, DHPConfig())
    change = ctrl.gains - before
    assert np.all(change[gentle, 3] == 0.0)
    assert np.abs(change[~gentle, 3]).max() > 0 and np.abs(change[:, 4]).max() > 0
    critic.weights = np.random.default_rng(0).normal(0, 0.1, critic.weights.shape)
    dhp_step(paper, critic, PaperCost("U2"), sur, X, u, DHPConfig())  # the same step unmasked moves them
    assert np.abs(paper.gains[gentle, 3] - before[gentle, 3]).max() > 0


def test_a_u2_controller_file_round_trips_and_bad_speed_laws_are_refused(tmp_path):
    ctrl = _u2(_controller())
    back = TSKController.load(ctrl.save(tmp_path / "controller.json"))
    assert back.speed_law == "u2"
    np.testing.assert_array_equal(back.fixed_gains, ctrl.fixed_gains)
    R, road = _batch(10)
    np.testing.assert_array_equal(back.forward(R, road)[0], ctrl.forward(R, road)[0])
    bad_rules = r"speed_law.fixed_slip_rules must be a list of rule indices 0-24, got \[3, 25\]"
    for law, match in [({"kind": "faster"}, "speed_law.kind must be one of .*got 'faster'"),
                       ({"kind": "u2", "fixed_slip_rules": [3, 25]}, bad_rules)]:
        d = ctrl.to_dict()
        d["metadata"]["speed_law"] = law
        (tmp_path / "bad.json").write_text(json.dumps(d))
        with pytest.raises(ValueError, match=f"bad.json: metadata.{match}"):
            TSKController.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="speed_law must be one of .*got 'faster'"):
        TuneConfig(speed_law="faster")
    assert TuneConfig().speed_law == "u2" and TSKController().speed_law == "paper"  # a file without it: the paper's
