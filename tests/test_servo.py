"""The steering servo (dhp.surrogate.servo) and the surrogate that carries it: the car's
slew and lag reproduced, exact Jacobians through both, files, and the paper's model kept."""

import json
from dataclasses import replace

import numpy as np
import pytest

from dhp.learn.cost import PaperCost
from dhp.learn.critic import TSKCritic, scales
from dhp.learn.train import DHPConfig, dhp_step
from dhp.learn.tune import initial_controller
from dhp.surrogate.bicycle import APPLIED, BicycleParams, Roads, Surrogate
from dhp.surrogate.servo import MAX_DEAD_TIME, SUBSTEPS, Servo
from tasks import s_curve
from tasks.interface import CONTROL_TIMESTEP, STEER_RATE

LAG = Servo(0.0243)


def _by_hand(tau, commands):
    """The MuJoCo car's steering written out (tasks.actuation's slew, then a first-order lag)."""
    h = CONTROL_TIMESTEP / SUBSTEPS
    target = angle = 0.0
    ends, means = [], []
    for c in commands:
        path = [angle]
        for _ in range(SUBSTEPS):
            target += min(max(c - target, -STEER_RATE * h), STEER_RATE * h)
            angle += (1 - np.exp(-h / tau)) * (target - angle)
            path.append(angle)
        ends.append(angle)
        means.append(np.trapezoid(path) / SUBSTEPS)
    return np.array(ends), np.array(means)


def test_the_servo_is_the_cars_slew_and_lag_and_step_agrees_with_response():
    commands = np.concatenate([np.full(5, 0.001), np.full(20, 0.1), np.full(10, -0.05)])  # small, then slewing
    ends, means = _by_hand(0.0243, commands)
    angles, applied = LAG.response(commands[None])
    np.testing.assert_allclose(angles[0], ends, atol=1e-15)
    np.testing.assert_allclose(applied[0], means, atol=1e-15)
    assert angles[0, 5] < 0.001 + STEER_RATE * CONTROL_TIMESTEP + 1e-12  # the slew limit holds it back
    # one period at a time from the servo's states gives the same, with a dead time too
    for dead in (0, 3):
        servo = Servo(0.0243, dead)
        state = servo.rest(1)
        got = []
        for c in commands:
            a, state = servo.step(state, np.array([c]))
            got.append(a[0])
        np.testing.assert_allclose(got, servo.response(commands[None])[1][0], atol=1e-15)
    states = LAG.states(commands)  # before each command acts: the angle the last period ended at
    np.testing.assert_allclose(states[1:, 1], ends[:-1], atol=1e-15)
    assert np.all(states[0] == 0.0)
    late = Servo(0.0243, 3).response(commands[None])[1][0]
    np.testing.assert_allclose(late[3:], applied[0, :-3], atol=1e-15)
    assert np.all(late[:3] == 0.0)


@pytest.mark.parametrize("dead", [0, 2])
def test_the_servo_jacobians_are_exact_slewing_or_not(dead):
    servo = Servo(0.03, dead)
    rng = np.random.default_rng(dead)
    state = rng.normal(0.0, 0.05, (6, servo.n_states))
    command = state[:, 0] + np.array([0.001, -0.001, 0.05, -0.05, 0.0015, 0.3])  # within and past the slew
    applied, after, d_applied, d_after = servo.step(state, command, jac=True)
    eps = 1e-7
    for col in range(servo.n_states + 1):
        plus, minus = state.copy(), state.copy()
        cp, cm = command.copy(), command.copy()
        if col < servo.n_states:
            plus[:, col] += eps
            minus[:, col] -= eps
        else:
            cp += eps
            cm -= eps
        ap, sp = servo.step(plus, cp)
        am, sm = servo.step(minus, cm)
        np.testing.assert_allclose(d_applied[:, col], (ap - am) / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(d_after[:, :, col], (sp - sm) / (2 * eps), atol=1e-7)


@pytest.mark.parametrize("dead", [0, 2])
def test_the_surrogate_with_a_servo_has_exact_jacobians_on_both_backends(dead):
    p = replace(BicycleParams(), servo=Servo(0.0243, dead))
    roads = Roads([s_curve(150.0)] * 3, np.arange(3))
    fast, ref = (Surrogate(p, roads, v_hat=30.0, backend=b) for b in ("compiled", "numpy"))
    assert fast.width == 6 + 1 + 2 + dead and fast.r_width == 7 + 2 + dead
    X = fast.start(s=np.array([40.0, 80.0, 120.0]), y_e=0.1)
    X[:, APPLIED:] = np.random.default_rng(1).normal(0.0, 0.02, (3, fast.width - APPLIED))
    u = np.array([[0.03, 0.05], [0.021, 0.02], [-0.01, 0.1]])
    tr, tr_ref = fast.step(X, u, jac=True), ref.step(X, u, jac=True)
    for a, b in ((tr.X, tr_ref.X), (tr.R, tr_ref.R), (tr.dR_dR, tr_ref.dR_dR), (tr.dR_du, tr_ref.dR_du)):
        np.testing.assert_allclose(a, b, atol=1e-9)
    fd_R, fd_u = fast.finite_difference_jacobians(X, u)
    np.testing.assert_allclose(tr.dR_dR, fd_R, atol=1e-6)
    np.testing.assert_allclose(tr.dR_du, fd_u, atol=1e-6)
    # The command acts through the servo: less at once than the same angle put on the wheels.
    plain = Surrogate(BicycleParams(), roads, v_hat=30.0).step(X[:, :6], u, jac=True)
    assert np.all(np.abs(tr.dR_du[:, 2, 0]) < (0.5 if dead == 0 else 1e-12) * np.abs(plain.dR_du[:, 2, 0]))
    # R's first seven are the task's; the servo's states follow.
    np.testing.assert_allclose(tr.R[:, 7:], tr.X[:, APPLIED + 1:])


def test_dhp_trains_through_the_servos_states():
    """One DHP step on a surrogate with a servo: the critic and the targets have R's width, the
    controller's signal is finite and comes through the servo's states."""
    p = replace(BicycleParams(), servo=Servo(0.0243, 1))
    sur = Surrogate(p, Roads([s_curve(150.0)] * 2, np.arange(2)), v_hat=30.0)
    ctrl = initial_controller(BicycleParams())
    critic = TSKCritic(ctrl.antecedents, r_scale=scales(sur.r_width - 7))
    critic.weights[:] = np.random.default_rng(0).normal(0.0, 0.1, critic.weights.shape)
    before = ctrl.gains.copy()
    res = dhp_step(ctrl, critic, PaperCost("U2"), sur, sur.start(s=60.0, y_e=0.2), np.zeros((2, 2)), DHPConfig())
    assert res.critic_error.shape == (2, sur.r_width) and np.all(np.isfinite(res.critic_error))
    assert not np.array_equal(ctrl.gains, before)


def test_servo_files_round_trip_and_old_files_load_as_the_papers_model():
    p = replace(BicycleParams(), servo=Servo(0.025, 2))
    text = json.dumps(p.to_dict())
    assert BicycleParams.from_dict(json.loads(text)) == p
    old = BicycleParams().to_dict()
    del old["servo"]
    assert BicycleParams.from_dict(old).servo is None
    bad = p.to_dict()
    bad["servo"]["dead_time"] = MAX_DEAD_TIME + 1
    with pytest.raises(ValueError, match=r"servo dead_time must be an integer number of control periods in \[0, 5\]"):
        BicycleParams.from_dict(bad)
    bad["servo"] = {"time_constant": 0.02}
    with pytest.raises(ValueError, match="servo must have exactly the keys"):
        BicycleParams.from_dict(bad)
    with pytest.raises(ValueError, match=r"servo time_constant must be in \[0.001, 0.5\], got 0.0"):
        Servo(0.0)
    with pytest.raises(ValueError, match="control period"):
        Surrogate(replace(BicycleParams(), servo=Servo(0.02, dt=0.01)), Roads([s_curve(150.0)]), v_hat=30.0)
    with pytest.raises(ValueError, match=r"state must have shape \(N, 9\)"):
        Surrogate(replace(BicycleParams(), servo=LAG), Roads([s_curve(150.0)]), v_hat=30.0).step(
            np.zeros((1, 6)), np.zeros((1, 2)))
