"""Controller, critic and cost derivatives against finite differences; controller files."""

import json

import numpy as np
import pytest

from dhp.learn.antecedents import N_RULES
from dhp.learn.cost import PaperCost
from dhp.learn.critic import TSKCritic
from dhp.learn.fuzzy import TSKController, blend, grafted, prestructure


def _batch(n=40, seed=0):
    rng = np.random.default_rng(seed)
    R = np.column_stack([rng.normal(0, 0.03, n), rng.uniform(15, 45, n), rng.normal(0, 0.2, n),
                         rng.normal(0, 0.8, n), rng.normal(0, 0.1, n), rng.normal(0, 4, n),
                         rng.normal(0, 2, n)])
    k = rng.uniform(-0.01, 0.01, n)
    k_sharp = np.abs(k) + rng.uniform(0.0, 0.003, n)  # the speed preview sees at least as sharp a road
    road = np.column_stack([R[:, 1] * k, rng.uniform(-3, 3, n), np.full(n, 30.0), k, R[:, 1] * k_sharp])
    return R, road


def _controller(seed=1):
    return TSKController(np.random.default_rng(seed).normal(0, 0.3, (N_RULES, 6)))


def _road_moving_with_v(road, R, dv):
    """rho_hat = v k and rho_ahead = v k_sharp: the previewed curvatures are held when v moves."""
    out = road.copy()
    for col in (0, 4):
        out[:, col] = road[:, col] / R[:, 1] * (R[:, 1] + dv)
    return out


def _fd_wrt_state(f, R, road, eps=1e-6):
    """Central differences of ``f(R, road)`` along each component of R, ``(7, ...)``."""
    out = []
    for j in range(7):
        e = np.zeros(7)
        e[j] = eps
        rp = _road_moving_with_v(road, R, eps) if j == 1 else road
        rm = _road_moving_with_v(road, R, -eps) if j == 1 else road
        out.append((f(R + e, rp) - f(R - e, rm)) / (2 * eps))
    return out


def test_controller_derivative_wrt_state_matches_finite_differences():
    ctrl = _controller()
    R, road = _batch()
    _, du_dR, _ = ctrl.forward(R, road)
    for j, fd in enumerate(_fd_wrt_state(lambda r, rd: ctrl.forward(r, rd)[0], R, road)):
        np.testing.assert_allclose(du_dR[:, :, j], fd, rtol=1e-6, atol=1e-8)


def test_controller_derivative_wrt_gains_matches_finite_differences():
    ctrl = _controller()
    R, road = _batch(8)
    _, _, phi = ctrl.forward(R, road)
    eps = 1e-6
    for r, c in [(0, 0), (7, 1), (12, 2), (3, 3), (24, 4), (18, 5)]:
        plus, minus = TSKController(ctrl.gains.copy()), TSKController(ctrl.gains.copy())
        plus.gains[r, c] += eps
        minus.gains[r, c] -= eps
        fd = (plus.forward(R, road)[0] - minus.forward(R, road)[0]) / (2 * eps)
        analytic = phi[:, c // 3, r, c % 3]
        np.testing.assert_allclose(fd[:, c // 3], analytic, rtol=1e-6, atol=1e-10)
        np.testing.assert_allclose(fd[:, 1 - c // 3], 0.0, atol=1e-10)


def test_firing_strengths_normalise_and_peak_at_their_centres():
    ctrl = TSKController()
    road = np.array([[0.1 * 35.0 / 35.0, 0.0, 30.0, 0.0]])
    w = ctrl.firing(road, np.array([35.0]))
    assert w.sum() == pytest.approx(1.0)
    rho_c, v_c = ctrl.antecedents.rho_c, ctrl.antecedents.v_c
    best = np.argmax(w[0])
    assert (rho_c[best], v_c[best]) == (0.1, 35.0)


@pytest.mark.parametrize("name", ["U1", "U2"])
def test_cost_gradients_match_finite_differences(name):
    cost = PaperCost(name)
    R, road = _batch(seed=3)
    road[:, 0] = 0.2 * np.sign(road[:, 0] + 1e-9)  # well above the limit at most speeds
    u = np.zeros((len(R), 2))
    _, grad, grad_u = cost.evaluate(R, u, road)
    for j, fd in enumerate(_fd_wrt_state(lambda r, rd: cost.evaluate(r, u, rd)[0], R, road)):
        np.testing.assert_allclose(grad[:, j], fd, rtol=1e-6, atol=1e-6)
    assert np.all(grad_u == 0)


def test_critic_learns_a_linear_map_by_normalised_lms():
    critic = TSKCritic()
    R, road = _batch(200, seed=4)
    M = np.random.default_rng(5).normal(0, 1, (7, 7))
    target = (R / critic.r_scale) @ M.T
    for _ in range(3000):  # updates are summed over the batch: lr * N must stay below ~2
        critic.update(R, road, target, lr=0.008)
    err = np.abs(critic(R, road) - target).max() / np.abs(target).max()
    assert err < 0.02


def test_prestructure_scales_biases_by_rule_centres():
    ctrl = prestructure(0.02, 0.03)
    a = ctrl.antecedents
    np.testing.assert_allclose(ctrl.gains[:, 0], 0.02 * a.rho_c / 0.1)
    np.testing.assert_allclose(ctrl.gains[:, 3], 0.03 * a.v_c / 30.0)
    assert np.all(ctrl.gains[:, [1, 2, 4, 5]] == 0)


def test_controller_file_round_trip_and_bad_files(tmp_path):
    ctrl = _controller()
    ctrl.metadata["seed"] = 3
    path = ctrl.save(tmp_path / "controller.json")
    back = TSKController.load(path)
    np.testing.assert_array_equal(back.gains, ctrl.gains)
    assert back.metadata == {"seed": 3}
    obs = {"state": np.array([0.0, 30.0, 0.0, 0.5, 0.02, 1.0, 0.0]), "road": np.array([0.05, 0.0, 30.0, 0.0, 0.1])}
    np.testing.assert_array_equal(back.act(obs), ctrl.act(obs))
    (tmp_path / "broken.json").write_text('{"kind": "TSKController", "gains": [[1, 2]]')
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        TSKController.load(tmp_path / "broken.json")
    d = ctrl.to_dict()
    d["gains"][0][0] = "x"
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="bad.json: gains must be a 25x6 array of numbers"):
        TSKController.load(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        TSKController.load(tmp_path / "missing.json")
    old = ctrl.to_dict()
    del old["inputs"]  # a file from before the speed rules had their own input
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match="old.json: rules fire on None.*tune again"):
        TSKController.load(tmp_path / "old.json")
    nan = TSKController(ctrl.gains.copy())
    nan.gains[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        nan.save(tmp_path / "nan.json")
    assert not (tmp_path / "nan.json").exists()


def _gain_change(config, step: int = 0) -> np.ndarray:
    """The controller's change in one DHP step from a fixed state and a fixed random critic
    (the zero critic of a fresh run would give no controller gradient at all)."""
    from dhp.learn.train import dhp_step
    from dhp.learn.tune import initial_controller, make_surrogate
    from dhp.surrogate.bicycle import BicycleParams

    p = BicycleParams()
    sur = make_surrogate(p)
    X = sur.start(y_e=0.3, psi_e=0.02)
    ctrl, critic = initial_controller(p), TSKCritic()
    critic.weights = np.random.default_rng(0).normal(0, 0.1, critic.weights.shape)
    before = ctrl.gains.copy()
    dhp_step(ctrl, critic, PaperCost("U2"), sur, X, np.zeros((len(X), 2)), config, step=step)
    return ctrl.gains - before


def test_actor_rate_decays_as_documented_and_scales_the_update():
    from dhp.learn.train import DHPConfig

    cfg = DHPConfig(actor_lr=2e-3, actor_lr_decay=500.0)
    assert cfg.actor_rate(0) == pytest.approx(2e-3)
    assert cfg.actor_rate(500) == pytest.approx(1e-3) and cfg.actor_rate(1500) == pytest.approx(5e-4)
    assert DHPConfig(actor_lr_decay=0.0).actor_rate(10 ** 6) == DHPConfig().actor_lr
    with pytest.raises(ValueError, match="actor_lr_decay"):
        DHPConfig(actor_lr_decay=-1.0)
    first, later = _gain_change(cfg, step=0), _gain_change(cfg, step=1500)  # only the rate differs
    assert np.abs(first).max() > 0
    np.testing.assert_allclose(later, first * 0.25, rtol=1e-9, atol=1e-15)


def test_a_large_step_is_scaled_into_the_trust_region_keeping_its_direction():
    from dhp.learn.train import DHPConfig

    # the first step is well inside 1.0 and far outside 1e-6
    free, trusted = (_gain_change(DHPConfig(trust_gain_step=trust)) for trust in (1.0, 1e-6))
    assert 1e-6 < np.abs(free).max() < 1.0
    assert np.abs(trusted).max() == pytest.approx(1e-6)
    np.testing.assert_allclose(trusted, free * (1e-6 / np.abs(free).max()), rtol=1e-6, atol=1e-18)
    with pytest.raises(ValueError, match="max_gain_step must be >= trust_gain_step"):
        DHPConfig(trust_gain_step=1.0, max_gain_step=0.5)


def test_critics_do_not_share_their_input_scale():
    from dhp.learn.critic import R_SCALE

    a, b = TSKCritic(), TSKCritic()
    a.r_scale[0] = 99.0
    assert b.r_scale[0] == R_SCALE[0] != 99.0


def test_a_controller_carries_its_policy_previews_and_surrogate():
    from tasks.interface import ACTION_SPEC

    ctrl = prestructure(10.0, 5.0)  # biases far outside the action bounds
    R, road = _batch(50, seed=6)
    u = ctrl.policy(R, road)
    assert np.all(u >= ACTION_SPEC.minimum) and np.all(u <= ACTION_SPEC.maximum)
    assert np.any(u == ACTION_SPEC.maximum)  # clipped, not scaled
    assert ctrl.previews == {"preview_time": 0.25, "speed_preview_time": 2.0}  # the task's defaults
    ctrl.metadata["config"] = {"preview_time": 0.5, "speed_preview_time": 1.0}
    assert ctrl.previews == {"preview_time": 0.5, "speed_preview_time": 1.0}
    from dhp.surrogate.bicycle import BicycleParams

    assert ctrl.surrogate_params() == BicycleParams()
    ctrl.metadata["trained_on"] = {"params": BicycleParams(mass=700.0).to_dict()}
    assert ctrl.surrogate_params().mass == 700.0


@pytest.mark.parametrize("servo", ["none", "first order", "compliant"])
@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_a_transitions_R_is_what_the_next_step_observes(servo, backend):
    """dhp.learn.train.Model's contract, which train_loop relies on to skip an observe per step:
    step(X, u).R equals observe(step(X, u).X, u)[0] along a drive through turns: bit for bit on
    the compiled backend (training's), within 1e-15 on the numpy reference (v_dot's last bit)."""
    from dataclasses import replace

    from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate
    from dhp.surrogate.servo import Compliance, Servo
    from tasks.track import s_curve

    servos = {"none": None, "first order": Servo(0.0243, 1),
              "compliant": Servo(0.0223, compliance=Compliance((0.0,) * 3, (-0.1, 0.45, -0.14), 0.8),
                                 natural_frequency=81.0)}
    params = replace(BicycleParams(), servo=servos[servo])
    sur = Surrogate(params, Roads([s_curve(150.0, 1), s_curve(250.0, -1)], np.arange(2)), [30.0, 25.0],
                    backend=backend)
    X, u = sur.start(), np.zeros((2, 2))
    for k in range(150):
        u = np.array([[0.02 * np.sin(0.05 * k), 0.01], [-0.015, -0.02 * np.cos(0.1 * k)]])
        tr = sur.step(X, u, jac=True)
        if backend == "compiled":
            np.testing.assert_array_equal(tr.R, sur.observe(tr.X, u)[0])
        else:
            np.testing.assert_allclose(tr.R, sur.observe(tr.X, u)[0], rtol=1e-14, atol=1e-15)
        X = tr.X
    assert np.ptp(X[:, 2]) > 0.05  # the cars turned


def test_a_blend_acts_as_the_same_mean_of_its_controllers_actions():
    """fuzzy.blend: the weighted mean of the gains drives the weighted mean of the actions (the rules
    are linear in their consequents), at every state; one structure only; weights that are not a
    convex combination refused."""
    R, road = _batch()
    a, b = _controller(1), _controller(2)
    a.metadata["config"] = b.metadata["config"] = {"preview_time": 0.3}
    mixed = blend([a, b], [0.3, 0.7])
    np.testing.assert_allclose(mixed.forward(R, road)[0], 0.3 * a.forward(R, road)[0] + 0.7 * b.forward(R, road)[0],
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(blend([a, b]).gains, (a.gains + b.gains) / 2)
    assert mixed.metadata == a.metadata and mixed.metadata is not a.metadata
    b.metadata["config"] = {"preview_time": 0.5}
    with pytest.raises(ValueError, match="controllers of one structure only; their look-aheads differ"):
        blend([a, b])
    for wrong in ([0.5, 0.6], [1.2, -0.2], [1.0]):
        with pytest.raises(ValueError, match="blend's weights must be 2 non-negative numbers that sum to 1"):
            blend([a, a], wrong)


def test_a_graft_takes_the_named_consequents_of_its_donor_and_keeps_the_rest():
    """fuzzy.grafted: the donor's K0 in every rule, every other consequent the controller's own (so
    its steering at zero errors and zero speed error is the donor's); unknown names refused."""
    a, b = _controller(1), _controller(2)
    g = grafted(a, b, ("K0",))
    np.testing.assert_array_equal(g.gains[:, 0], b.gains[:, 0])
    np.testing.assert_array_equal(g.gains[:, 1:], a.gains[:, 1:])
    R, road = _batch()
    R[:, [3, 4]] = 0.0  # on the road's line, heading along it: the steering is the biases' alone
    np.testing.assert_allclose(g.forward(R, road)[0][:, 0], b.forward(R, road)[0][:, 0], rtol=1e-12)
    assert not np.allclose(g.forward(R, road)[0][:, 0], a.forward(R, road)[0][:, 0])
    with pytest.raises(ValueError, match="consequents to take must be some of"):
        grafted(a, b, ("K9",))
