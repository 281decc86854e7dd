"""Baselines: each drives a road end to end; the LQR design; J* is a lower bound on the surrogate."""

import math

import numpy as np
import pytest

import tasks
from dhp.evaluate.baselines import ScheduledLQR, untuned
from dhp.evaluate.optimal import optimal_cost
from dhp.evaluate.validate import validate
from dhp.learn.lq import linearise, riccati_gain, static_gain, with_dead_time
from dhp.surrogate.bicycle import BicycleParams
from tasks.track import s_curve

P = BicycleParams()


@pytest.fixture(scope="module")
def lqr():
    return ScheduledLQR(P)


def test_each_baseline_drives_a_road_end_to_end_in_mujoco_and_on_the_surrogate(lqr):
    spec = tasks.TRAINING_CURVES[3]
    for name, ctrl in (("lqr", lqr), ("untuned", untuned(P))):
        (res,) = validate(ctrl, [spec], params=P)
        for plant in ("mujoco", "surrogate"):
            m = res.metrics[plant]
            assert m["status"] in ("finished", "crashed") and math.isfinite(m["cost"]), (name, plant)
        if name == "lqr":
            assert res.metrics["mujoco"]["status"] == "finished"
            assert res.metrics["mujoco"]["max_abs_ye"] < 0.5


def test_lqr_gains_solve_the_riccati_equation_and_the_scalar_closed_form():
    A, B, a, b, _ = linearise(P, 30.0)
    Q = np.diag([0.0, 0.0, 1.0, 13.0])
    S = np.array([[20.0]])
    K, Pm = riccati_gain(A, B, Q, S)
    residual = A.T @ Pm @ A - A.T @ Pm @ B @ np.linalg.solve(S + B.T @ Pm @ B, B.T @ Pm @ A) + Q - Pm
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(Pm))
    assert np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1.0)  # the closed loop is stable
    # Speed loop: scalar DARE p = a^2 p - (a b p)^2 / (s + b^2 p) + q, solved by hand.
    q, s = 1.0 / 20.0, 2.0
    # b^2 p^2 + (s - a^2 s - q b^2) p - q s = 0
    c2, c1, c0 = b * b, s - a * a * s - q * b * b, -q * s
    p = (-c1 + math.sqrt(c1 * c1 - 4 * c2 * c0)) / (2 * c2)
    k_closed = a * b * p / (s + b * b * p)
    k_scipy, _ = riccati_gain(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[s]]))
    assert k_scipy[0, 0] == pytest.approx(k_closed, rel=1e-9)


def test_lqr_speed_law_respects_the_comfort_limit(lqr):
    R = np.array([[0.0, 35.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    road = np.array([[0.0, 0.0, 35.0, 0.0, 0.2]])  # a straight now, 7 m/s^2 asked ahead at 35 m/s
    assert lqr.forward(R, road)[0][0, 1] < 0  # brakes before the turn
    road_gentle = np.array([[0.05, 0.0, 35.0, 0.05 / 35.0, 0.05]])
    assert lqr.forward(R, road_gentle)[0][0, 1] > 0  # holds speed against drag


def test_optimal_reference_is_not_above_any_controllers_cost_on_the_surrogate(lqr):
    track = s_curve(150.0, straight=40.0, arc=90.0)
    warm = {"lqr": lqr.policy, "untuned": untuned(P).policy}
    res = optimal_cost(P, track, 30.0, warm, max_iter=4)
    for name in warm:
        assert res.cost <= res.warm_start_costs[name] + 1e-12
        assert res.optimised_costs[name] <= res.warm_start_costs[name] + 1e-12
    assert res.cost < min(res.warm_start_costs.values())  # the optimisation found something better
    # The best trajectory, driven again as a full trace, is the one that costs J*.
    assert res.best in warm and res.optimised_costs[res.best] == res.cost
    assert res.metrics["status"] == "finished"
    assert res.metrics["cost"] == pytest.approx(res.cost, rel=1e-9)
    assert 0 < res.metrics["max_sustained_lat_acc"] < 30.0 ** 2 / 150.0 + 1.0


@pytest.mark.parametrize("kwargs", [{"knot_time": 0.0}, {"knot_time": 11.0}, {"max_iter": 0}])
def test_optimal_reference_rejects_a_bad_resolution_naming_it(kwargs, lqr):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        optimal_cost(P, s_curve(150.0, straight=40.0, arc=90.0), 30.0, {"lqr": lqr.policy}, **kwargs)


def test_a_crashed_untuned_drive_never_stands_for_j_star():
    """Its J stops accruing at the crash: on eval_30 it once read 1.95 against a whole-road J* of 7."""
    from dhp.evaluate.compare import untuned_bounds_optimum

    assert not untuned_bounds_optimum({"crashed": True, "cost": 1.95}, 7.0)
    assert untuned_bounds_optimum({"crashed": False, "cost": 1.95}, 7.0)
    assert not untuned_bounds_optimum({"crashed": False, "cost": 8.0}, 7.0)


def test_the_dead_time_model_is_the_plant_fed_its_input_d_periods_late():
    A, B, *_ = linearise(P, 30.0)
    Q = np.diag([0.0, 0.0, 1.0, 13.0])
    assert all(a is b for a, b in zip(with_dead_time(A, B, Q, 0), (A, B, Q)))
    d = 3
    A_d, B_d, Q_d = with_dead_time(A, B, Q, d)
    u = np.random.default_rng(0).normal(size=(12, 1))
    x, z = np.zeros(4), np.zeros(4 + d)
    for k in range(12):
        x = A @ x + B @ (u[k - d] if k >= d else np.zeros(1))
        z = A_d @ z + B_d @ u[k]
        np.testing.assert_allclose(z[:4], x, atol=1e-15)
    np.testing.assert_array_equal(z[4:], u[-d:, 0])  # the commands still in flight
    assert np.all(Q_d[4:] == 0) and np.all(Q_d[:, 4:] == 0)


def test_an_lqr_designed_through_the_dead_time_damps_the_delayed_loop_the_plain_one_does_not():
    d = 5  # 100 ms at 20 ms
    plain, told = ScheduledLQR(P), ScheduledLQR(P, dead_time=d)
    A, B, *_ = linearise(P, 35.0)
    A_d, B_d, _ = with_dead_time(A, B, np.zeros((4, 4)), d)
    K_plain = np.concatenate([plain.gains(np.array([35.0]))[0][0], np.zeros(d)])
    K_told = told.gains(np.array([35.0]))[0][0]
    radius = [max(abs(np.linalg.eigvals(A_d - B_d @ K[None]))) for K in (K_plain, K_told)]
    assert radius[1] < 1.0 and radius[1] < radius[0] - 0.02, radius


def test_a_dead_time_lqr_keeps_its_cars_commands_and_refuses_bad_values():
    told = ScheduledLQR(P, dead_time=2)
    R, road = np.zeros((2, 7)), np.zeros((2, 5))
    R[:, 1], road[:, 2] = 30.0, 30.0
    R[0, 3] = 0.5  # the first car 0.5 m off the line
    first = told.policy(R, road)
    assert first[0, 0] != first[1, 0]
    second = told.policy(R, road)  # the same states, but the first car's correction is now in flight
    assert abs(second[0, 0]) < abs(first[0, 0])
    with pytest.raises(ValueError, match="2 cars and was called with 3"):
        told.policy(np.zeros((3, 7)), np.zeros((3, 5)))
    for bad in (-1, 2.5, 26):
        with pytest.raises(ValueError, match=f"dead_time must be .* got {bad!r}"):
            ScheduledLQR(P, dead_time=bad)
    with pytest.raises(ValueError, match="lat_acc_limit must be a positive"):
        ScheduledLQR(P, lat_acc_limit=0.0)


def _delayed_cost(A, B, Q, S, d, K):
    """The LQ cost of u = -K x through d periods of dead time from unit initial states (or inf)."""
    from scipy.linalg import solve_discrete_lyapunov

    A_d, B_d, Q_d = with_dead_time(A, B, Q, d)
    K_d = np.concatenate([K, np.zeros(d)])[None]
    closed = A_d - B_d @ K_d
    if max(abs(np.linalg.eigvals(closed))) >= 1.0:
        return math.inf
    P_d = solve_discrete_lyapunov(closed.T, Q_d + K_d.T @ S @ K_d)
    return float(np.trace(P_d[:4, :4]))


def test_the_best_static_gain_is_the_riccati_gain_without_a_dead_time_and_softer_through_one():
    A, B, *_ = linearise(P, 35.0)
    Q, S = np.diag([0.0, 0.0, 1.0, 13.0]), np.array([[20.0]])
    K, _ = riccati_gain(A, B, Q, S)
    np.testing.assert_allclose(static_gain(A, B, Q, S, 0, 0.5 * K[0]), K[0], rtol=1e-3, atol=1e-4)
    d = 5
    through, _ = riccati_gain(*with_dead_time(A, B, Q, d), S)
    best = static_gain(A, B, Q, S, d, through[0, :4])
    costs = [_delayed_cost(A, B, Q, S, d, k) for k in (K[0], through[0, :4], best)]
    assert costs[2] < min(costs[:2]), costs  # better than the plain gains and than the queue design's x part
    assert abs(best[2]) < abs(K[0, 2]) and abs(best[3]) < abs(K[0, 3])  # softer on y_e and psi_e
    static = ScheduledLQR(P, dead_time=d, static=True)
    gains = static.gains(np.array([35.0]))[0]
    assert gains.shape == (1, 4) and np.all(gains[0, :2] == 0)  # y_e and psi_e alone, no commands in flight
    assert np.all(gains[0, 2:] > 0)
    R, road = np.zeros((3, 7)), np.zeros((3, 5))
    R[:, 1], road[:, 2] = 30.0, 30.0
    np.testing.assert_array_equal(static.policy(R, road), static.policy(R[:1], road[:1]).repeat(3, 0))
