"""Identification: the fitting code recovers known parameters; MuJoCo end to end; bad input."""

from dataclasses import replace

import numpy as np
import pytest

from dhp.surrogate.bicycle import BicycleParams, step_world, world_derivatives
from dhp.surrogate.identify import (
    FITTED,
    Record,
    _get,
    excitation_set,
    fit,
    fit_compliance,
    fit_steering,
    identify,
    paper_nominal,
    predict,
    run_manoeuvre,
    validation_set,
    with_servo,
)
from dhp.surrogate.servo import Compliance, Servo
from tasks.interface import CONTROL_TIMESTEP
from tasks.tyre import MagicFormula


def surrogate_record(p: BicycleParams, m) -> Record:
    """The manoeuvre driven on the surrogate itself (the 'plant' with hidden parameters)."""
    X = np.zeros((1, 6))
    X[0, 1] = m.speed
    R, U, A = [], [], []
    for k in range(int(round(m.duration / CONTROL_TIMESTEP))):
        r = np.array([X[0, 0], X[0, 1], X[0, 2], 0.0, 0.0, X[0, 1] - m.speed, 0.0])
        u = np.asarray(m.inputs(k * CONTROL_TIMESTEP, {"state": r}), dtype=float)[None]
        xdot, _ = world_derivatives(p, X, u)
        R.append(r)
        U.append(u[0])
        A.append(X[0, 1] * (xdot[0, 0] + X[0, 2]))
        X = step_world(p, X, u)
    return Record(m.name, np.array(R), np.array(U), np.array(A))


def test_fit_recovers_hidden_parameters_when_the_plant_is_the_surrogate():
    hidden = replace(BicycleParams(), front=MagicFormula(B=12.0, C=1.4, D=2900.0, E=-1.0),
                     rear=MagicFormula(B=18.0, C=1.2, D=3400.0, E=-1.0), drag=0.33, rolling=90.0,
                     yaw_inertia=1200.0, cg_height=0.3)
    records = [surrogate_record(hidden, m) for m in excitation_set(0, quick=True)]
    held = [surrogate_record(hidden, m) for m in validation_set(5, 2)]
    res = fit(records, held)  # starts from the defaults, which differ from `hidden`
    for name, _, _ in FITTED:
        est = res.estimates[name]
        if est["identified"]:
            assert est["value"] == pytest.approx(_get(hidden, name), rel=0.03), name
            lo, hi = est["ci95"]
            assert lo <= _get(hidden, name) <= hi or abs(est["value"] / _get(hidden, name) - 1) < 1e-3, name
    identified = [n for n, e in res.estimates.items() if e["identified"]]
    assert {"front.D", "rear.D", "drag", "yaw_inertia"} <= set(identified)
    assert max(res.held_out_nrmse.values()) < 1e-3  # a perfect model predicts the unseen data


def test_the_drive_servos_give_is_recovered_where_the_plant_has_one():
    """``drive="give"`` fits ``drive_give_speed`` beside ``FITTED``: on a surrogate plant whose
    tyres see kappa v / (v + 2 m/s) it comes back within 5 %, inside its interval; without it
    (the paper's drive) the same data leave the speed predicted worse."""
    hidden = replace(BicycleParams(), drag=0.33, rolling=90.0, cg_height=0.3, drive_give_speed=2.0)
    records = [surrogate_record(hidden, m) for m in excitation_set(0, quick=True)]
    held = [surrogate_record(hidden, m) for m in validation_set(5, 2)]
    res = fit(records, held, max_nfev=30, drive="give")
    est = res.estimates["drive_give_speed"]
    assert est["identified"] and est["value"] == pytest.approx(2.0, rel=0.05)
    assert est["ci95"][0] <= 2.0 <= est["ci95"][1] or abs(est["value"] / 2.0 - 1) < 1e-3
    assert res.params.drive_give_speed == est["value"]
    plain = fit(records, held, max_nfev=30)
    assert plain.params.drive_give_speed == 0.0 and "drive_give_speed" not in plain.estimates
    assert res.held_out_nrmse["v"] < plain.held_out_nrmse["v"]
    with pytest.raises(ValueError, match=r"drive must be one of \('command', 'give', 'lagged', 'delayed'\), "
                                         r"got 'slack'"):
        fit(records, held, drive="slack")


def test_the_cars_drive_reaches_its_tyres_a_physics_step_into_each_period():
    """MuJoCo's speed answers a slip step in its first period with 0.89 of the second period's
    gain at 20 and at 40 m/s: the tyre forces come from each 2 ms step's measured wheel spin, so
    a new slip reaches them one physics step late (and the servo's spin-up: 2.2 ms). What
    ``drive="lagged"`` puts in the surrogate (the one-step ``dR'/du`` then within 3 % on a straight,
    README)."""
    from dhp.surrogate.identify import DRIVE_DELAY_SPEEDS, fit_drive_delay, mujoco_drive_response

    responses = [mujoco_drive_response(v) for v in DRIVE_DELAY_SPEEDS]
    measured = fit_drive_delay(responses)
    assert 0.0018 < measured["delay_s"] < 0.003
    a, b = measured["delay_by_speed_s"]
    assert abs(a - b) < 0.1 * measured["delay_s"]  # the same at both speeds: a delay, not a give
    for r in responses:
        g = r["mujoco"]
        assert g[0] < 0.92 * g[1] and abs(g[2] / g[1] - 1) < 0.02  # only the first period is short


def test_the_cars_drive_steers_its_wheels_into_a_turn_by_slip_times_yaw_rate():
    """MuJoCo's front wheels answer a held slip step in a steady turn by turning into it (both
    directions, the same size), in proportion to the yaw rate at a speed (a turn three times as
    tight: three times the turn); per unit of yaw rate the turn grows with the speed (0.31 / 0.41 /
    0.46 s at 20 / 30 / 40 m/s), and ``drive_steer``, measured at 30 m/s, is within 35 % of it at
    the report's two speeds; on a straight the wheels do not turn. What ``drive_steer`` puts in the
    surrogate (docs/IDENTIFICATION.md)."""
    from dhp.surrogate.identify import fit_drive_steer, mujoco_drive_steer

    measured = fit_drive_steer()
    left, right = measured["by_point"]
    assert left["angle_per_slip"] > 0.02 and right["angle_per_slip"] == pytest.approx(-left["angle_per_slip"], rel=0.02)
    assert 0.2 < measured["drive_steer_s"] < 0.6
    gentle, tight = (mujoco_drive_steer(20.0, a) for a in (2.0, 6.0))
    assert tight["yaw_rate"] > 2.5 * gentle["yaw_rate"]
    assert tight["drive_steer_s"] == pytest.approx(gentle["drive_steer_s"], rel=0.1)  # linear in the yaw rate
    slow, fast = (mujoco_drive_steer(v, 4.0)["drive_steer_s"] for v in (20.0, 40.0))
    assert slow < measured["drive_steer_s"] < fast
    assert 0.65 * measured["drive_steer_s"] < slow and fast < 1.35 * measured["drive_steer_s"]
    straight = mujoco_drive_steer(30.0, 0.0, periods=3)
    assert abs(straight["angle_per_slip"]) < 1e-6 and straight["drive_steer_s"] is None


def test_the_drive_steer_brings_every_one_step_dr_du_within_15_percent():
    """``drive_steer=True`` (the paper's drive, the drive's measured steer of the wheels; off by
    default): the quick identification's one-step ``dR'/du`` is within 15 % of MuJoCo's at every
    operating point of the report, its yaw inertia within 10 % of the car's; the same parameters
    without the steer miss at the cornering points (the slip's yaw-rate answer there)."""
    from dhp.surrogate.identify import DEFAULT_DRIVE_STEER, compare_jacobians

    assert DEFAULT_DRIVE_STEER is False
    result, doc = identify(seed=0, quick=True, workers=2, drive_steer=True)
    assert doc["provenance"]["drive_steer"]
    assert result.params.drive_steer == doc["report"]["drive"]["steer"]["drive_steer_s"]
    assert abs(result.params.yaw_inertia / 1016.0 - 1) < 0.10
    errors = [r["rel_error_dR_du"] for r in doc["report"]["jacobian_comparison"]]
    assert len(errors) == 4 and max(errors) < 0.15
    without = [r["rel_error_dR_du"] for r in compare_jacobians(replace(result.params, drive_steer=0.0))]
    assert max(without) > 0.15 and all(w > e for w, e in zip(without[2:], errors[2:]))  # the cornering points


def test_the_delayed_drive_brings_every_one_step_dr_du_within_15_percent():
    """``drive="delayed"`` (the drive's measured delay without the give, docs/IDENTIFICATION.md):
    the quick identification carries the measured 2.2 ms and fits no give, and its one-step
    ``dR'/du`` is within 15 % of MuJoCo's at every operating point of the report; the same
    parameters with the delay taken out miss by 5 points more on the straights (the first
    period's slip; without the drive's steer too, by more than 15 %)."""
    from dhp.surrogate.identify import check_drive_model, compare_jacobians, fitted_parameters

    result, doc = identify(seed=0, quick=True, drive="delayed", workers=2)
    assert 0.0018 < result.params.drive_delay < 0.003 and result.params.drive_give_speed == 0.0
    assert "drive_give_speed" not in result.estimates and fitted_parameters("delayed") == fitted_parameters()
    errors = [r["rel_error_dR_du"] for r in doc["report"]["jacobian_comparison"]]
    assert len(errors) == 4 and max(errors) < 0.15
    undelayed = [r["rel_error_dR_du"] for r in compare_jacobians(replace(result.params, drive_delay=0.0))]
    assert all(u > e + 0.05 for u, e in zip(undelayed[:2], errors[:2]))
    plain = [r["rel_error_dR_du"] for r in compare_jacobians(replace(result.params, drive_delay=0.0, drive_steer=0.0))]
    assert max(plain) > 0.15
    with pytest.raises(ValueError, match="drive 'delayed' needs a steering servo"):
        check_drive_model("delayed", "command")


@pytest.mark.slow
def test_mujoco_identification_end_to_end_meets_the_targets_and_beats_the_paper_nominal():
    result, doc = identify(seed=0, quick=False)
    held = result.held_out_nrmse
    assert held["rho"] <= 0.05 and held["beta"] <= 0.15 and held["v"] <= 0.02
    nominal = result.held_out_nrmse_nominal
    assert all(held[s] < nominal[s] for s in held)
    assert doc["provenance"]["car_model_hash"] and doc["provenance"]["seed"] == 0


def test_reduced_mujoco_identification_beats_the_paper_nominal_model():
    ms = excitation_set(0, quick=True)
    records = [run_manoeuvre(m) for m in ms[::2]]
    held = [run_manoeuvre(m) for m in validation_set(1000, 2)]
    res = fit(records, held)
    assert res.held_out_nrmse["rho"] < res.held_out_nrmse_nominal["rho"]
    assert res.held_out_nrmse["beta"] < res.held_out_nrmse_nominal["beta"]
    assert res.held_out_nrmse["rho"] < 0.06
    assert res.held_out_nrmse_nominal["rho"] > res.held_out_nrmse["rho"]
    # The nominal baseline is what the paper's numbers give, not our defaults.
    assert paper_nominal().front == paper_nominal().rear


def _good(n=200):
    R = np.zeros((n, 7))
    R[:, 1] = 20.0
    return Record("ok", R, np.zeros((n, 2)), np.zeros(n))


@pytest.mark.parametrize("record, match", [
    (Record("empty", np.zeros((0, 7)), np.zeros((0, 2)), np.zeros(0)), "empty"),
    (Record("short", np.zeros((20, 7)), np.zeros((20, 2)), np.zeros(20)), "0.40 s long"),
    (Record("nan", np.full((200, 7), np.nan), np.zeros((200, 2)), np.zeros(200)), "NaN"),
    (Record("shape", np.zeros((200, 7)), np.zeros((199, 2)), np.zeros(200)), "inconsistent shapes"),
    (Record("steer", np.zeros((200, 7)), np.zeros((200, 2)), np.zeros(200), np.zeros(150)), "steer has shape"),
    (Record("steer_nan", np.zeros((200, 7)), np.zeros((200, 2)), np.zeros(200), np.full(200, np.nan)), "steer has NaN"),
])
def test_bad_records_are_refused_before_fitting(record, match):
    with pytest.raises(ValueError, match=match):
        fit([record], [_good()])
    with pytest.raises(ValueError, match="no fitting records"):
        fit([], [_good()])
    with pytest.raises(ValueError, match="no held-out records"):
        fit([_good()], [])


def test_mujoco_transition_jacobian_in_r_coordinates_is_consistent():
    from dhp.surrogate.identify import mujoco_transition_jacobians

    dR, du, R0, u0 = mujoco_transition_jacobians(20.0, 0.0)
    assert np.all(np.isfinite(dR)) and np.all(np.isfinite(du))
    # Kinematics any plant must share at 20 m/s over 20 ms: y_e' = y_e + v dt psi_e + ...
    assert dR[3, 3] == pytest.approx(1.0, abs=1e-3)
    assert dR[3, 4] == pytest.approx(20.0 * 0.02, rel=0.02)
    assert dR[1, 1] == pytest.approx(1.0, abs=0.01)
    assert du[2, 0] > 0  # steering left raises the yaw rate
    assert du[1, 1] > 0  # more slip, more speed


def test_the_steering_servo_lag_is_recovered_from_commands_and_measured_angles():
    """fit_steering on angles the slew-and-lag model made at 40 ms: 40 ms back, a tight interval,
    and the slew limit visible (a step of 0.2 rad takes 0.2 s to reach the target)."""
    rng = np.random.default_rng(3)
    commands = np.repeat(rng.uniform(-0.2, 0.2, (4, 10)), 25, axis=1)  # held 0.5 s each
    angles = Servo(0.04).response(commands)[0]
    step = Servo(0.001).response(np.full((1, 20), 0.2))[0][0]
    assert step[4] == pytest.approx(0.1, abs=2e-3) and step[-1] == pytest.approx(0.2, abs=1e-6)
    lengths = (250, 200, 250, 120)  # unequal records: the shorter ones are not padded into the score
    records = [Record(f"r{i}", np.zeros((n, 7)), np.column_stack([c[:n], np.zeros(n)]), np.zeros(n), a[:n])
               for i, (c, a, n) in enumerate(zip(commands, angles, lengths))]
    got = fit_steering(records)
    assert got["time_constant_s"] == pytest.approx(0.04, rel=1e-5) and got["nrmse"] < 1e-6
    assert got["dead_time_s"] == 0.0 and got["order"] == 1 and got["natural_frequency_rad_s"] is None
    # A second-order servo (80 rad/s, the same 40 ms lag behind a ramp) is told apart where the
    # commands step within a period (small steps every period, as the PRBS manoeuvre drives).
    dither = commands + np.repeat(rng.choice([-0.0015, 0.0015], (4, 250)), 1, axis=1)
    knuckle = Servo(0.04, natural_frequency=80.0).response(dither)[0]
    stepped = [replace(r, u=np.column_stack([c[:len(r.u)], np.zeros(len(r.u))]), steer=a[:len(r.u)])
               for r, c, a in zip(records, dither, knuckle)]
    second = fit_steering(stepped)
    assert second["order"] == 2 and second["natural_frequency_rad_s"] == pytest.approx(80.0, rel=1e-4)
    assert second["time_constant_s"] == pytest.approx(0.04, rel=1e-4) and second["damping_ratio"] == pytest.approx(1.6)
    lo, hi = second["ci95_natural_frequency"]
    assert lo - 1e-6 <= 80.0 <= hi + 1e-6 and hi - lo < 1.0
    assert second["nrmse"] < 1e-6 < second["nrmse_first_order"]
    # The same commands reaching the servo three periods late (the sweep's steering delay): found.
    late = Servo(0.04, dead_time=3).response(commands)[0]
    delayed = fit_steering([replace(r, steer=a[:len(r.steer)]) for r, a in zip(records, late)])
    assert delayed["dead_time_s"] == pytest.approx(0.06) and delayed["time_constant_s"] == pytest.approx(0.04, rel=1e-5)
    lo, hi = got["ci95"]
    assert lo <= got["time_constant_s"] <= hi and hi - lo < 1e-3
    # The body behind the servo sees each period's mean wheel angle: between the angles at its ends.
    applied = with_servo(records[0], Servo(0.04)).u[:, 0]
    ends = np.concatenate([[0.0], angles[0, :len(applied) - 1]]), angles[0, :len(applied)]
    assert np.all((applied >= np.minimum(*ends) - 1e-12) & (applied <= np.maximum(*ends) + 1e-12))
    assert not np.allclose(applied, records[0].u[:, 0])
    with pytest.raises(ValueError, match="no record holds the measured steering angle"):
        fit_steering([_good()])


def test_the_compliance_is_recovered_and_the_model_is_scored_on_its_own_states():
    """fit_compliance on angles a known compliance made along a drive (MuJoCo's states measured,
    the deflection added to the servo's angle): its lagged coefficients and decay come back,
    the angle's residual vanishes. predict() runs the compliant model on its own states: on the
    record it drove, the record comes back; held_out_nrmse is that prediction's."""
    lag = Compliance(now=(0.0, 0.0, 0.0), lagged=(-0.1, 0.4, -0.12), decay=0.6)
    truth = replace(BicycleParams(), servo=Servo(0.0243, compliance=lag))
    rng = np.random.default_rng(4)
    records = []
    for i in range(3):
        commands = np.repeat(rng.uniform(-0.04, 0.04, 12), 25)  # held 0.5 s each
        X, state, R, U, A, steer = np.zeros((1, 6)), truth.servo.rest(1), [], [], [], []
        X[0, 1] = 25.0 + 5 * i
        for c in commands:
            wheel, after = truth.servo.step(state, np.array([c]), body=X[:, :3])
            u = np.array([[wheel[0], 0.02]])
            xdot, _ = world_derivatives(truth, X, u)
            R.append([X[0, 0], X[0, 1], X[0, 2], 0.0, 0.0, 0.0, 0.0])
            U.append([c, 0.02])
            A.append(X[0, 1] * (xdot[0, 0] + X[0, 2]))
            # MuJoCo's wheel angle at the period's end: the servo's, deflected as in the period
            steer.append(after[0, 1] + wheel[0] - Servo(0.0243).step(state[:, :2], np.array([c]))[0][0])
            X, state = step_world(truth, X, u), after
        records.append(Record(f"r{i}", np.array(R), np.array(U), np.array(A), np.array(steer)))
    got = fit_compliance(records, Servo(0.0243))
    assert got["decay"] == 0.6 and got["now"] == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(got["lagged"], lag.lagged, atol=1e-8)
    assert got["nrmse"] < 1e-8 < got["nrmse_servo_alone"] and got["explained"] > 1 - 1e-9
    for (lo, hi), c in zip(got["ci95_lagged"], got["lagged"]):
        assert lo <= c <= hi
    both = fit_compliance(records, Servo(0.0243), now=("angle",))  # a coefficient on the period's own angle too
    assert abs(both["now"][2]) < 1e-8 and both["now"][:2] == [0.0, 0.0]
    np.testing.assert_allclose(predict(truth, records[1]), records[1].measured, atol=1e-9)
    plain = replace(truth, servo=Servo(0.0243))
    assert np.abs(predict(plain, records[1]) - records[1].measured).max() > 1e-4  # the deflection matters


def test_manoeuvres_driven_together_or_on_two_processes_give_the_records_driven_one_by_one():
    """run_manoeuvres (one batch of cars) and drive_manoeuvres(workers=2) against run_manoeuvre,
    manoeuvre by manoeuvre: the same records to the bit (their lengths differ)."""
    from dhp.surrogate.identify import drive_manoeuvres, run_manoeuvres

    ms = [*excitation_set(0, quick=True), *validation_set(1000, 3)]
    alone = [run_manoeuvre(m) for m in ms]
    together = run_manoeuvres(ms)
    fitting, held = drive_manoeuvres(0, quick=True, workers=2)
    assert len({len(r.R) for r in alone}) > 1
    for a, b, c in zip(alone, together, fitting + held):
        assert a.name == b.name == c.name
        for field in ("R", "u", "lat_acc", "steer"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            np.testing.assert_array_equal(getattr(a, field), getattr(c, field))


def test_a_manoeuvre_that_breaks_the_physics_is_named():
    """A car whose physics fails in a batch (its velocities made non-finite): the error names its manoeuvre."""
    from dhp.surrogate.identify import run_manoeuvres
    from tasks.car import Physics

    ms = excitation_set(0, quick=True)[:2]

    def broken(track):
        physics = Physics.build(track)

        def applied(u):
            physics.data.qvel[:] = np.nan
            return u
        return physics, applied, None

    with pytest.raises(ValueError, match=f"manoeuvre {ms[1].name!r} crashed the simulation"):
        run_manoeuvres(ms, perturbed=[lambda track: (None, None, None), broken])
