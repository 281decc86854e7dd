"""The single-track surrogate against closed forms, and its exact Jacobians."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate, step_world, world_derivatives
from tasks.track import Track, s_curve
from tasks.tyre import MagicFormula

P = BicycleParams()


def _world(beta=0.0, v=30.0, rho=0.0, n=1):
    X = np.zeros((n, 6))
    X[:, 0], X[:, 1], X[:, 2] = beta, v, rho
    return X


def _run(p, X, u, seconds, dt=0.02):
    for _ in range(int(round(seconds / dt))):
        X = step_world(p, X, u, dt)
    return X


@pytest.mark.parametrize("speed", [15.0, 25.0, 40.0])
def test_linear_yaw_rate_gain_matches_the_linear_bicycle(speed):
    p = replace(P, drag=0.0, rolling=0.0)
    delta = 0.002  # deep in the linear tyre range
    X = _run(p, _world(v=speed), np.array([[delta, 0.0]]), 8.0)
    k_us = p.understeer_gradient
    assert k_us > 0  # the default car understeers
    expected = speed / (p.wheelbase + k_us * speed ** 2)
    assert X[0, 2] / delta == pytest.approx(expected, rel=0.005)


def test_coasting_under_drag_alone_matches_the_closed_form():
    p = replace(P, rolling=0.0)
    v0, t = 40.0, 10.0
    X = _run(p, _world(v=v0), np.zeros((1, 2)), t)
    assert X[0, 1] == pytest.approx(v0 / (1 + p.drag * v0 * t / p.mass), rel=1e-7)


def test_lateral_acceleration_saturates_at_the_tyre_limit():
    limit = (P.front.D + P.rear.D) / P.mass
    lat = []
    for delta in (0.02, 0.05, 0.1, 0.2, 0.3):
        X = _world(v=30.0)
        u = np.array([[delta, 0.0]])
        for _ in range(50):  # 1 s: saturated or not, before the car spins far
            X = step_world(P, X, u)
            xdot, _ = world_derivatives(P, X, u)
            lat.append(X[0, 1] * (xdot[0, 0] + X[0, 2]))
    lat = np.abs(np.array(lat))
    assert lat.max() <= limit * 1.001
    assert lat.max() > 0.9 * limit


def test_left_and_right_turns_are_mirror_images():
    flip = np.array([-1, 1, -1, -1, 1, -1])  # beta, v, rho, psi, x, y
    X = _world(v=30.0, beta=0.01, rho=0.05)
    left = _run(P, X, np.array([[0.03, 0.05]]), 3.0)
    right = _run(P, X * flip, np.array([[-0.03, 0.05]]), 3.0)
    np.testing.assert_allclose(right, left * flip, atol=1e-12)


def test_rk4_step_is_accurate_against_a_fine_reference():
    roads = Roads([s_curve(150.0, straight=40.0, arc=150.0)])
    coarse, fine = (Surrogate(P, roads, 40.0, dt=dt) for dt in (0.02, 0.0002))
    Xc = Xf = coarse.start()
    for _ in range(250):  # 5 s at 40 m/s through the turns, steering with the road
        k = roads.curvature(Xc[:, 3])
        u = np.column_stack([2.8 * k - 0.02 * Xc[:, 4] - 0.3 * Xc[:, 5], np.full(1, 0.02)])
        Xc = coarse.step(Xc, u).X
        for _ in range(100):
            Xf = fine.step(Xf, u).X
    err = np.abs(Xc - Xf)[0]
    assert err[1] < 1e-4 and err[4] < 1e-3 and err[5] < 1e-5 and err[2] < 1e-5


def _random_states(n, seed):
    rng = np.random.default_rng(seed)
    X = np.column_stack([
        rng.normal(0, 0.08, n), rng.uniform(12, 45, n), rng.normal(0, 0.3, n),
        rng.uniform(0, 400, n), rng.normal(0, 1.0, n), rng.normal(0, 0.15, n),
    ])
    # Saturated tyres and braking: slip angles and slips past the peaks.
    u = np.column_stack([rng.normal(0, 0.15, n), rng.uniform(-1.0, 0.4, n)])
    return X, u


def _rel_err(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_plant_jacobians_match_finite_differences():
    X, u = _random_states(50, 0)
    X[:, 3] = np.random.default_rng(1).uniform(-np.pi, np.pi, 50)  # psi for the world frame
    _, dX, dU = step_world(P, X, u, jac=True)
    eps = 1e-6
    fd_x = np.stack([(step_world(P, X + eps * e, u) - step_world(P, X - eps * e, u)) / (2 * eps)
                     for e in np.eye(6)], axis=2)
    fd_u = np.stack([(step_world(P, X, u + eps * e) - step_world(P, X, u - eps * e)) / (2 * eps)
                     for e in np.eye(2)], axis=2)
    assert _rel_err(dX, fd_x) < 1e-6
    assert _rel_err(dU, fd_u) < 1e-6


@pytest.mark.parametrize("params", [P, replace(P, cg_height=0.5), replace(P, cg_height=0.5, drive_give_speed=2.5),
                                    replace(P, cg_height=0.5, drive_steer=0.4)],
                         ids=["paper", "load-transfer", "drive-give", "drive-steer"])
def test_road_jacobians_match_the_papers_perturbation_through_the_model(params):
    tracks = [s_curve(100.0), s_curve(300.0, -1), Track.from_segments([(500.0, 0.0)])]
    X, u = _random_states(60, 2)
    sur = Surrogate(params, Roads(tracks, np.arange(60) % 3), v_hat=30.0)
    tr = sur.step(X, u, jac=True)
    fd_R, fd_u = sur.finite_difference_jacobians(X, u)
    assert _rel_err(tr.dR_dR, fd_R) < 1e-6
    assert _rel_err(tr.dR_du, fd_u) < 1e-6
    assert np.all(tr.dR_dR[:, :, 5:] == 0)  # v_e and v_dot are outputs, not coordinates


def test_augmented_state_follows_the_contract():
    sur = Surrogate(P, Roads([s_curve(150.0)]), v_hat=30.0)
    X = sur.start(s=60.0, y_e=0.3, psi_e=0.02, speed=28.0)
    u = np.array([[0.01, 0.05]])
    tr = sur.step(X, u)
    R = tr.R[0]
    assert R[1] == pytest.approx(tr.X[0, 1]) and R[5] == pytest.approx(tr.X[0, 1] - 30.0)
    assert R[3] == tr.X[0, 4] and R[4] == pytest.approx(tr.X[0, 5])
    v_dot = (sur.step(tr.X, u, jac=False).X[0, 1] - tr.X[0, 1]) / 0.02
    assert R[6] == pytest.approx(v_dot, rel=0.05)  # instantaneous vs mean over the next step
    # pose is consistent with the road geometry
    pose = sur.pose(tr.X)[0]
    proj = sur.roads.tracks[0].project(np.array(pose[0]), np.array(pose[1]))
    assert float(proj.y_e) == pytest.approx(tr.X[0, 4], abs=1e-9)


def test_road_reuse_returns_what_a_fresh_surrogate_computes():
    """The surrogate reuses its last road only for the same s and v, and hands out copies."""
    make = lambda: Surrogate(P, Roads([s_curve(150.0)] * 2, np.arange(2)), v_hat=30.0)  # noqa: E731
    sur = make()
    X1 = sur.start(s=60.0, speed=28.0)
    X2 = X1.copy()
    X2[1, 3] += 5.0  # one car moved on, the other did not
    first = sur.road(X1)
    first[:] = np.nan  # a caller writing into its result does not reach the next one
    for X in (X1, X2, X1, X1):
        np.testing.assert_array_equal(sur.road(X), make().road(X))


def test_low_speed_is_finite_down_to_standstill():
    X = _world(v=0.0)
    for _ in range(500):
        X = step_world(P, X, np.array([[0.0, 0.05]]))
        assert np.all(np.isfinite(X))
    assert 5.0 < X[0, 1] < 60.0  # it drove off, without blowing up
    # Steering at standstill: regularised (not physical) below v_low, but bounded.
    X = _world(v=0.0)
    for _ in range(250):
        X = step_world(P, X, np.array([[0.3, 0.0]]))
        assert np.all(np.isfinite(X)) and abs(X[0, 2]) < 2.0 and abs(X[0, 1]) < 3.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(mass=-1.0), "mass"), (dict(l_f=float("nan")), "l_f"), (dict(drag=-0.1), "drag"),
    (dict(yaw_inertia=0.0), "yaw_inertia"), (dict(front="tyre"), "front"),
])
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BicycleParams(**kwargs)


@pytest.mark.parametrize("X, u, match", [
    (np.zeros((2, 5)), np.zeros((2, 2)), "state must have shape"),
    (np.zeros((2, 6)), np.zeros((3, 2)), "action must have shape"),
    (np.full((1, 6), np.nan), np.zeros((1, 2)), "finite"),
    (np.zeros((1, 6)), np.array([[np.inf, 0.0]]), "finite"),
])
def test_bad_inputs_are_refused(X, u, match):
    with pytest.raises(ValueError, match=match):
        step_world(P, X, u)


def test_load_transfer_shifts_braking_to_the_front():
    X = _world(v=30.0)
    plain = world_derivatives(P, X, np.array([[0.0, -0.05]]))[0][0, 1]
    transfer = world_derivatives(replace(P, cg_height=0.5), X, np.array([[0.0, -0.05]]))[0][0, 1]
    assert transfer < plain < 0  # braking loads the front (braked) axle: more braking force


def test_the_drive_servo_gives_way_more_at_low_speed():
    """With ``drive_give_speed`` c the tyres see kappa v / (v + c): the speed's response to the slip
    command shrinks by v / (v + c) at small slip (linear tyre), more at 20 m/s than at 40."""
    ratios = []
    for v in (20.0, 40.0):
        J = [world_derivatives(p, _world(v=v), np.array([[0.0, 0.0]]), jac=True)[1][0, 1, 7]
             for p in (P, replace(P, drive_give_speed=2.0))]
        ratios.append(J[1] / J[0])
        assert ratios[-1] == pytest.approx(v / (v + 2.0), rel=1e-9)
    assert ratios[0] < ratios[1] < 1.0


def test_the_drive_steers_the_wheels_by_slip_times_yaw_rate_and_not_on_a_straight():
    """With ``drive_steer`` s the body sees the wheels at ``delta + s kappa rho``: in a left turn
    driving (kappa > 0) the car yaws in harder, as with that much more steer; braking the other
    way; on a straight (rho = 0) nothing changes, so the paper's straight-line drive is kept."""
    s, kappa, rho = 0.4, 0.05, 0.2
    X = _world(v=25.0)
    X[0, 2] = rho
    steered = replace(P, drive_steer=s)
    for k in (kappa, -kappa):
        with_steer = world_derivatives(steered, X, np.array([[0.02, k]]))[0]
        as_angle = world_derivatives(P, X, np.array([[0.02 + s * k * rho, k]]))[0]
        np.testing.assert_allclose(with_steer, as_angle, rtol=1e-12)
        plain = world_derivatives(P, X, np.array([[0.02, k]]))[0]
        assert (with_steer[0, 2] > plain[0, 2]) == (k > 0)  # driving turns it in, braking out
    straight = _world(v=25.0)
    np.testing.assert_array_equal(world_derivatives(steered, straight, np.array([[0.0, 0.1]]))[0],
                                  world_derivatives(P, straight, np.array([[0.0, 0.1]]))[0])
    with pytest.raises(ValueError, match=r"drive_steer must be in \[-5.0, 5.0\], got 9"):
        replace(P, drive_steer=9.0)


def test_json_round_trip_and_unknown_keys():
    p = replace(P, front=MagicFormula(B=11.0, C=1.4, D=3000.0, E=-0.3), drag=0.35, cg_height=0.4,
                drive_give_speed=1.5, drive_steer=0.4)
    text = json.dumps(p.to_dict(), allow_nan=False)
    assert BicycleParams.from_dict(json.loads(text)) == p
    old = {k: v for k, v in p.to_dict().items() if k != "drive_give_speed"}  # a file from before the field
    assert BicycleParams.from_dict(old) == replace(p, drive_give_speed=0.0)
    older = {k: v for k, v in p.to_dict().items() if k != "drive_steer"}
    assert BicycleParams.from_dict(older) == replace(p, drive_steer=0.0)
    with pytest.raises(ValueError, match=r"drive_give_speed must be a number in \[0.0, 50.0\], got -1"):
        BicycleParams.from_dict({**p.to_dict(), "drive_give_speed": -1.0})
    with pytest.raises(ValueError, match="unknown bicycle parameters"):
        BicycleParams.from_dict({"mass": 600.0, "wings": 2})
    assert math.isclose(BicycleParams().yaw_inertia, 650 * 1.25 * 1.25)
