"""The steering servo (dhp.surrogate.servo) and the surrogate that carries it: the car's
slew and lag reproduced, the body's deflection of the wheels (compliance), exact Jacobians
through all of it, files, and the paper's model kept."""

import json
from dataclasses import replace

import numpy as np
import pytest

from dhp.learn.cost import PaperCost
from dhp.learn.critic import TSKCritic, scales
from dhp.learn.train import DHPConfig, dhp_step
from dhp.learn.tune import initial_controller
from dhp.surrogate.bicycle import APPLIED, BicycleParams, Roads, Surrogate
from dhp.surrogate.servo import MAX_DEAD_TIME, SUBSTEPS, Compliance, Servo, identified_example
from tasks import s_curve
from tasks.interface import CONTROL_TIMESTEP, STEER_RATE

LAG = Servo(0.0243)
BENT = Compliance(now=(0.3, 0.4, 0.05), lagged=(-0.1, 0.4, -0.12), decay=0.6)  # all six, as an identification may give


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


@pytest.mark.parametrize("dead, compliance, w", [(0, None, None), (2, None, None), (0, BENT, None), (2, BENT, None),
                                                 (0, None, 80.0), (2, BENT, 80.0)])
def test_the_servo_jacobians_are_exact_slewing_or_not(dead, compliance, w):
    servo = Servo(0.03, dead, compliance=compliance, natural_frequency=w)
    rng = np.random.default_rng(dead)
    state = rng.normal(0.0, 0.05, (6, servo.n_states))
    command = state[:, 0] + np.array([0.001, -0.001, 0.05, -0.05, 0.0015, 0.3])  # within and past the slew
    body = np.column_stack([rng.normal(0.0, 0.02, 6), [25.0, 30.0, 0.5, 40.0, 22.0, 35.0], rng.normal(0.0, 0.1, 6)])
    applied, after, d_applied, d_after = servo.step(state, command, jac=True, body=body)
    n = servo.n_states
    assert d_applied.shape == (6, n + 4) and d_after.shape == (6, n, n + 4)
    eps = 1e-7

    def nudged(col, h):  # the columns: the states, the command, then the body's beta, v, rho
        st, c, b = state.copy(), command.copy(), body.copy()
        if col < n:
            st[:, col] += h
        elif col == n:
            c += h
        else:
            b[:, col - n - 1] += h
        return servo.step(st, c, body=b)

    for col in range(n + 4):
        (ap, sp), (am, sm) = nudged(col, eps), nudged(col, -eps)
        np.testing.assert_allclose(d_applied[:, col], (ap - am) / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(d_after[:, :, col], (sp - sm) / (2 * eps), atol=1e-7)
    if compliance is None:  # the body does not reach a servo without a compliance
        assert not d_applied[:, n + 1:].any() and not d_after[:, :, n + 1:].any()
    else:  # the car at 0.5 m/s: rho / v taken at MIN_FEATURE_SPEED, so nothing of v
        assert d_applied[2, n + 2] == 0.0 and d_after[2, -2, n + 2] == 0.0


def test_the_second_order_servo_is_the_knuckle_against_its_actuator():
    """Second order: angle'' = w^2 (target - angle) - 2 zeta w angle', zeta = time_constant w / 2,
    written out with a fine Euler integration; behind a ramp it lags as the first-order servo of
    the same time constant does, but a small step reaches the wheels more slowly at first (what
    MuJoCo's one-period response shows, README)."""
    w, tau = 80.0, 0.02
    servo = Servo(tau, natural_frequency=w)
    assert servo.damping_ratio == pytest.approx(0.8) and servo.n_states == 3 and servo.state_names[2] == "steer_rate"
    commands = np.concatenate([np.full(5, 0.001), np.full(30, 0.1), np.full(10, -0.05)])
    h, fine = CONTROL_TIMESTEP / SUBSTEPS, 200
    target = angle = rate = 0.0
    ends = []
    for c in commands:
        for _ in range(SUBSTEPS):
            target += min(max(c - target, -STEER_RATE * h), STEER_RATE * h)
            for _ in range(fine):
                acc = w * w * (target - angle) - 2 * 0.8 * w * rate
                rate += acc * h / fine
                angle += rate * h / fine
        ends.append(angle)
    angles, applied = servo.response(commands[None])
    np.testing.assert_allclose(angles[0], ends, atol=1e-5)  # Euler at 10 us: first-order accurate
    state = servo.rest(1)
    for c, a in zip(commands, applied[0]):
        got, state = servo.step(state, np.array([c]))
        assert got[0] == pytest.approx(a, abs=1e-15)
    first = Servo(tau)
    ramp = np.linspace(0.0, 0.2, 40)  # slower than the slew limit: the target is the command
    lag1, lag2 = (ramp[-5] - s.response(ramp[None])[0][0, -5] for s in (first, servo))
    assert lag2 == pytest.approx(lag1, rel=0.1)  # held per period, sampled at its end: within 10 %
    one1, one2 = (s.response(np.full((1, 1), 0.001))[1][0, 0] for s in (first, servo))
    assert one2 < 0.8 * one1
    with pytest.raises(ValueError, match=r"natural_frequency must be None \(first order\) or in \[5.0, 1000.0\]"):
        Servo(tau, natural_frequency=1.0)


def test_the_compliance_deflects_the_servos_angle_by_its_features_and_their_lag():
    """One period written out: wheel = a + now . f + lagged . L and L <- decay L + (1 - decay) f,
    f = [beta, rho / v, a]; with every coefficient zero it is the servo alone."""
    servo = Servo(0.0243, 1, compliance=BENT)
    state = np.array([[0.01, 0.008, 0.02, 0.001, 0.004, 0.009]])  # target, angle, one waiting, L
    body = np.array([[0.012, 28.0, 0.15]])
    wheel, after = servo.step(state, np.array([0.05]), body=body)
    a, core = Servo(0.0243, 1).step(state[:, :3], np.array([0.05]))
    f = np.array([0.012, 0.15 / 28.0, a[0]])
    np.testing.assert_allclose(wheel[0], a[0] + np.dot(BENT.now, f) + np.dot(BENT.lagged, state[0, 3:]), atol=1e-15)
    np.testing.assert_allclose(after[0, :3], core[0], atol=1e-15)
    np.testing.assert_allclose(after[0, 3:], 0.6 * state[0, 3:] + 0.4 * f, atol=1e-15)
    flat = Servo(0.0243, 1, compliance=Compliance((0.0,) * 3, (0.0,) * 3, 0.6))
    np.testing.assert_allclose(flat.step(state, np.array([0.05]), body=body)[0], a, atol=1e-15)
    with pytest.raises(ValueError, match=r"needs the body's state \[beta, v, rho\]"):
        servo.step(state, np.array([0.05]))
    with pytest.raises(ValueError, match=r"body must have shape \(1, 3\)"):
        servo.step(state, np.array([0.05]), body=np.zeros((1, 2)))
    # at rest its lag holds the features of the car as it is, so that a steady car stays steady
    rest = servo.rest(1, 0.02, body=body)
    np.testing.assert_allclose(rest[0, 3:], [0.012, 0.15 / 28.0, 0.02])
    held = np.array([0.02, 0.02, 0.02])  # the servo's own states already hold 0.02
    assert np.allclose(rest[0, :3], held)


@pytest.mark.parametrize("dead, compliance, w, drive", [
    (0, None, None, 0.0), (2, None, None, 0.0), (1, BENT, None, 0.0), (1, BENT, 80.0, 0.0), (1, BENT, 80.0, 0.002),
    (0, None, None, 0.006), (1, BENT, 80.0, -0.002)])
def test_the_surrogate_with_a_servo_has_exact_jacobians_on_both_backends(dead, compliance, w, drive):
    """(A negative ``drive``: no delay, the drive's steer of the wheels instead, the default's body.)"""
    p = replace(BicycleParams(), servo=Servo(0.0243, dead, compliance=compliance, natural_frequency=w),
                drive_delay=max(drive, 0.0), drive_steer=0.4 if drive < 0 else 0.0)
    roads = Roads([s_curve(150.0)] * 3, np.arange(3))
    fast, ref = (Surrogate(p, roads, v_hat=30.0, backend=b) for b in ("compiled", "numpy"))
    extra = (0 if compliance is None else 3) + (0 if w is None else 1) + (drive > 0)
    assert fast.width == 6 + 1 + 2 + dead + extra and fast.r_width == 7 + 2 + dead + extra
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


def test_a_drive_delay_moves_its_share_of_each_slip_step_into_the_next_period():
    """With ``drive_delay`` d the body sees ``(1 - d/dt)`` of a slip step in its first period and
    the whole from the second (the last slip is state): the speed's first-period gain from the
    slip is ``1 - d/dt`` of the undelayed model's, and from then on the delayed drive lags it by
    exactly ``d`` (its speed after n periods is the undelayed one's ``d`` earlier, to first order)."""
    servo = Servo(0.0223, natural_frequency=81.3)
    base = replace(BicycleParams(), servo=servo)
    roads = Roads([s_curve(400.0)])
    gains = {}
    for delay in (0.0, 0.005):
        sur = Surrogate(replace(base, drive_delay=delay), roads, v_hat=30.0)
        speeds = []
        for du in (1e-3, -1e-3):
            X = sur.start(s=10.0)
            v = []
            for _ in range(4):
                X = sur.step(X, np.array([[0.0, 0.01 + du]])).X
                v.append(X[0, 1])
            speeds.append(np.array(v))
        gains[delay] = np.diff(np.concatenate([[30.0], speeds[0]])) - np.diff(np.concatenate([[30.0], speeds[1]]))
    assert sur.r_width == 7 + 3 + 1 and sur.extra_state_names[-1] == "drive_last_slip"
    assert gains[0.005][0] / gains[0.0][0] == pytest.approx(0.75, rel=0.02)
    np.testing.assert_allclose(gains[0.005][1:], gains[0.0][1:], rtol=0.02)
    with pytest.raises(ValueError, match=r"a drive delay \(0.002 s\) needs a steering servo"):
        Surrogate(replace(BicycleParams(), drive_delay=0.002), roads, v_hat=30.0)


def test_dhp_takes_a_drive_delays_memory_as_exogenous():
    """DHP on a surrogate with a drive delay: the last slip is a pure one-period memory of the
    action (``Surrogate.memory_states``), exogenous to DHP (its Jacobian path zeroed, so its
    costate is not used): critics differing only in that output move the controller the same;
    without the delay the same change to a servo state's output moves it otherwise."""
    servo = Servo(0.0243, 1)
    for delay, same in ((0.002, True), (0.0, False)):
        sur = Surrogate(replace(BicycleParams(), servo=servo, drive_delay=delay),
                        Roads([s_curve(150.0)] * 2, np.arange(2)), v_hat=30.0)
        assert sur.memory_states == ((sur.r_width - 1,) if delay else ())
        moved = []
        for bump in (0.0, 5.0):
            ctrl = initial_controller(BicycleParams())
            critic = TSKCritic(ctrl.antecedents, r_scale=scales(sur.extra_state_names))
            critic.weights[:] = np.random.default_rng(0).normal(0.0, 0.1, critic.weights.shape)
            critic.weights[:, -1, :] += bump  # the last output: the drive's memory (or the servo's last state)
            dhp_step(ctrl, critic, PaperCost("U2"), sur, sur.start(s=60.0, y_e=0.2), np.full((2, 2), 0.01),
                     DHPConfig())
            moved.append(ctrl.gains.copy())
        assert np.array_equal(moved[0], moved[1]) == same


def test_a_critic_of_the_widest_model_loads_back():
    """The widest R there is (a second-order servo with its compliance, the longest dead time, and
    a drive delay's memory): its critic's r_scale, saved, loads back; one component more is
    refused (``dhpcar bank`` on a ``--drive lagged`` run writes such a critic for 5 periods)."""
    servo = replace(identified_example(), dead_time=MAX_DEAD_TIME)
    sur = Surrogate(replace(BicycleParams(), servo=servo, drive_delay=0.0022),
                    Roads([s_curve(150.0)], np.arange(1)), v_hat=30.0)
    critic = TSKCritic(r_scale=scales(sur.extra_state_names))
    assert len(critic.r_scale) == sur.r_width
    again = TSKCritic.from_dict(critic.to_dict())
    np.testing.assert_array_equal(again.r_scale, critic.r_scale)
    wider = {**critic.to_dict(), "r_scale": critic.r_scale.tolist() + [0.05]}
    with pytest.raises(ValueError, match=rf"r_scale must be a list of 7 to {sur.r_width} numbers"):
        TSKCritic.from_dict(wider)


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
    for servo in (Servo(0.025, 2), Servo(0.025, 2, compliance=BENT),
                  Servo(0.025, 2, compliance=BENT, natural_frequency=80.0)):
        p = replace(BicycleParams(), servo=servo)
        text = json.dumps(p.to_dict())
        assert BicycleParams.from_dict(json.loads(text)) == p
    old = BicycleParams().to_dict()
    del old["servo"]
    assert BicycleParams.from_dict(old).servo is None
    older = replace(BicycleParams(), servo=Servo(0.025, 2)).to_dict()
    del older["servo"]["compliance"]  # a servo from before the compliance: none
    assert BicycleParams.from_dict(older).servo == Servo(0.025, 2)
    bent = replace(BicycleParams(), servo=Servo(0.025, compliance=BENT)).to_dict()
    bent["servo"]["compliance"]["decay"] = 1.0
    with pytest.raises(ValueError, match=r"servo.compliance.decay must be a number in \[0.0, 0.99\], got 1.0"):
        BicycleParams.from_dict(bent)
    bent["servo"]["compliance"] = {"now": [0, 0], "lagged": [0, 0, 0], "decay": 0.5}
    with pytest.raises(ValueError, match=r"servo.compliance.now"):
        BicycleParams.from_dict(bent)
    with pytest.raises(ValueError, match=r"compliance lagged must be 3 numbers in \[-10.0, 10.0\]"):
        Compliance((0.0,) * 3, (0.0, 11.0, 0.0), 0.5)
    bad = p.to_dict()
    bad["servo"]["dead_time"] = MAX_DEAD_TIME + 1
    with pytest.raises(ValueError, match=r"servo dead_time must be an integer number of control periods in \[0, 5\]"):
        BicycleParams.from_dict(bad)
    bad["servo"] = {"time_constant": 0.02}
    with pytest.raises(ValueError, match="servo must have the keys"):
        BicycleParams.from_dict(bad)
    with pytest.raises(ValueError, match=r"servo time_constant must be in \[0.001, 0.5\], got 0.0"):
        Servo(0.0)
    with pytest.raises(ValueError, match="control period"):
        Surrogate(replace(BicycleParams(), servo=Servo(0.02, dt=0.01)), Roads([s_curve(150.0)]), v_hat=30.0)
    with pytest.raises(ValueError, match=r"state must have shape \(N, 9\)"):
        Surrogate(replace(BicycleParams(), servo=LAG), Roads([s_curve(150.0)]), v_hat=30.0).step(
            np.zeros((1, 6)), np.zeros((1, 2)))


def test_the_critic_scales_each_steering_state_to_its_size_in_a_drive():
    """critic.scales by the steering states' names: on a drive of s_curve_10 through a second-order
    servo with a compliance, every steering state's peak over its scale is of order one (the
    task's seven are scaled so too), where one scale for all left the rate ten times too big and
    the lag of rho / v ten times too small."""
    from dhp.learn.fuzzy import TSKController
    from tasks import load

    ctrl = TSKController.load("tests/data/controller.json")
    servo = identified_example()
    env = load("s_curve_10")
    sur = Surrogate(replace(ctrl.surrogate_params(), servo=servo), Roads([env.task.track]), v_hat=env.task.speed,
                    **ctrl.previews)
    X, u, peaks = sur.start(), np.zeros((1, 2)), np.zeros(sur.r_width)
    for _ in range(600):
        R, road = sur.observe(X, u)
        u = ctrl.policy(R[:, :7], road)
        peaks = np.maximum(peaks, np.abs(R[0]))
        X = sur.step(X, u).X
    named, uniform = peaks[7:] / scales(servo.state_names)[7:], peaks[7:] / scales(servo.n_states)[7:]
    assert np.all((named > 0.2) & (named < 5.0)), dict(zip(servo.state_names, named))
    assert uniform.max() > 5.0 and uniform.min() < 0.2


def test_the_steering_path_over_threads_is_the_serial_one_to_the_bit():
    """From kernels.PARALLEL_BATCH cars the servo's step and its joining to the body's split the
    cars over threads (``kernels.on_threads``): the same numbers, bit for bit, as the serial pass (each car's step
    is its own)."""
    from dhp.surrogate import servo as servo_lib
    from dhp.surrogate.kernels import PARALLEL_BATCH

    servo = Servo(0.0223, 2, compliance=BENT, natural_frequency=81.3)
    p = replace(BicycleParams(), servo=servo, drive_delay=0.002)
    n = PARALLEL_BATCH + 7
    sur = Surrogate(p, Roads([s_curve(150.0)], np.zeros(n, dtype=int)), v_hat=30.0)
    rng = np.random.default_rng(5)
    X = sur.start(s=np.linspace(0.0, 300.0, n), y_e=rng.normal(0.0, 0.2, n))
    X[:, APPLIED:] = rng.normal(0.0, 0.02, (n, sur.width - APPLIED))
    u = np.column_stack([rng.normal(0.0, 0.03, n), rng.normal(0.02, 0.02, n)])
    threaded = sur.step(X, u, jac=True)
    follow, sys, slew = servo._constants
    args = (follow, sys, slew, servo.dead_time, servo.compliance.vector(), np.ascontiguousarray(X[:, APPLIED + 1:-1]),
            u[:, 0].copy(), np.ascontiguousarray(X[:, :3]), True)
    for a, b in zip(servo_lib._step_serial(*args), servo_lib._step(*args)):  # _step: on threads at this size
        assert np.array_equal(a, b)
    applied, after, d_applied, d_after = servo_lib._step_serial(*args)
    body, d_before = sur._body_parts(np.ascontiguousarray(X[:, :6]), np.column_stack([applied, u[:, 1]]), True,
                                     X[:, -1].copy())
    serial = servo_lib._compose_serial(body.X, body.R, body.dR_dR, body.dR_du, applied, after, d_applied, d_after,
                                       True, True, u[:, 1].copy(), d_before)
    for a, b in zip(serial, (threaded.X, threaded.R, threaded.dR_dR, threaded.dR_du)):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("dead, compliance, drive", [(0, None, 0.0), (2, BENT, 0.0), (2, BENT, 0.002)])
@pytest.mark.parametrize("jac", [True, False])
def test_the_steering_path_in_one_call_is_its_three_parts_to_the_bit(dead, compliance, drive, jac):
    """Below PARALLEL_BATCH cars the compiled surrogate steps servo, body and their joining in one
    call (Servo.step_along_roads): the same numbers as the three called one after the other."""
    from dhp.surrogate import servo as servo_lib

    p = replace(BicycleParams(), servo=Servo(0.0223, dead, compliance=compliance, natural_frequency=81.3),
                drive_delay=drive)
    n = 10
    sur = Surrogate(p, Roads([s_curve(150.0), s_curve(90.0, -1)], np.arange(n) % 2), v_hat=np.linspace(20, 40, n))
    rng = np.random.default_rng(6)
    X = sur.start(s=np.linspace(0.0, 250.0, n), y_e=rng.normal(0.0, 0.2, n))
    X[:, APPLIED:] = rng.normal(0.0, 0.02, (n, sur.width - APPLIED))
    u = np.column_stack([rng.normal(0.0, 0.03, n), rng.normal(0.02, 0.02, n)])
    fused = sur.step(X, u, jac=jac)
    stop = APPLIED + 1 + p.servo.n_states
    stepped = p.servo.step(X[:, APPLIED + 1:stop], u[:, 0], jac, body=X[:, :3])
    body_X, body_u = np.ascontiguousarray(X[:, :6]), np.column_stack([stepped[0], u[:, 1]])
    if drive:
        body, d_before = sur._body_parts(body_X, body_u, jac, X[:, stop].copy())
        drive_args = (u[:, 1], d_before)
    else:
        body, drive_args = sur._body_step(body_X, body_u, jac), ()
    if jac:
        parts = servo_lib.compose(body.X, body.R, body.dR_dR, body.dR_du, *stepped, True, *drive_args)
    else:
        no = np.zeros((0, 0, 0))
        parts = servo_lib.compose(body.X, body.R, no, no, *stepped, np.zeros((0, 0)), no, False,
                                  *drive_args)[:2] + (None, None)
    for a, b in zip((fused.X, fused.R, fused.dR_dR, fused.dR_du), parts):
        assert (a is None and b is None) or np.array_equal(a, b)


@pytest.mark.parametrize("dead", [0, 3, MAX_DEAD_TIME])
def test_the_servo_fits_the_dead_time_behind_a_drives_wheel_angles(dead):
    """The wheel angles a servo with ``dead`` waiting periods answers a noisy command sequence with
    (and a 0.1 mrad measurement noise) give that dead time back, its error the least by far."""
    rng = np.random.default_rng(dead)
    commands = np.cumsum(rng.normal(0.0, 2e-3, 60))
    angles = replace(LAG, dead_time=dead).response(commands)[0][0] + rng.normal(0.0, 1e-4, 60)
    fitted, errors = LAG.fit_dead_time(commands, angles)
    assert fitted == dead and len(errors) == MAX_DEAD_TIME + 1
    assert errors[dead] < 0.5 * np.min(np.delete(errors, dead))
    with pytest.raises(ValueError, match="two \\(T,\\) arrays with T >= 10"):
        LAG.fit_dead_time(commands[:5], angles[:5])
