"""The tyres' grip estimated while driving (dhp.evaluate.grip) and the bank's speed law slowing for it
(AdaptConfig.grip_speed, TSKController.grip), on real MuJoCo drives."""

from dataclasses import replace

import numpy as np
import pytest
from test_adapt import with_stored_servo

import tasks
from dhp.evaluate import sweep
from dhp.evaluate.adapt import AdaptConfig, adapt_drive
from dhp.evaluate.grip import GRIP_RANGE, GripEstimate
from dhp.learn.critic import TSKCritic, scales
from dhp.learn.fuzzy import TSKController
from dhp.learn.tune import with_speed_law
from dhp.surrogate.servo import identified_example
from tasks.cost import u2_steady_speeds

CONTROLLER = "tests/data/controller.json"
ROAD = "s_curve_10"  # the sharpest of the ten: U2 slows for its turns on less grip


@pytest.fixture(scope="module")
def controller():
    return TSKController.load(CONTROLLER)


@pytest.fixture(scope="module")
def u2(controller):
    """The test controller with the "u2" speed law (the main job's), the one ``grip`` slows."""
    ctrl = TSKController(controller.gains.copy(), controller.antecedents, dict(controller.metadata))
    return with_speed_law(ctrl, controller.surrogate_params(), "u2")


def _same_bank(folder, controller: TSKController):
    """A stand-in bank holding ``controller`` for every dead time; its folder."""
    for d in range(6):
        (folder / f"dead_time_{d}").mkdir(parents=True)
        controller.save(folder / f"dead_time_{d}" / "controller.json")
    return folder


def _estimates(controller, perturbation: dict, road: str = "s_curve_04", until: float = 6.0) -> dict:
    """The estimate after 1 s (on the straight before the first turn) and after ``until`` s of a frozen
    drive of the car ``perturbation`` makes (its sensor noise as given)."""
    (case,) = sweep.fixed_cases(perturbation, specs=[tasks.road(road)])
    env, applied, sensed = sweep._case_env(case, controller, None, None)
    grip = GripEstimate(controller.surrogate_params())
    ts, out = env.reset(), {}
    for k in range(1, int(round(until / 0.02)) + 1):
        sent = applied(controller.policy(sensed(ts.observation["state"])[None], ts.observation["road"][None])[0])
        ts = env.step(sent)
        physics = env.physics
        grip.add(sensed(ts.observation["state"]), float(np.mean(physics.steering_angles())), float(sent[1]),
                 physics.path_accelerations())
        if k == 50:
            out["straight"] = grip.value
    out["turned"] = grip.value
    return out


@pytest.mark.parametrize("friction", [0.65, 1.0])
def test_the_grip_is_estimated_on_the_straight_and_after_the_first_turn(controller, friction):
    """From the slip that holds the car's speed on the straight (the slip-slope: the drive's force per
    slip scales with the grip) to within 0.1, and from the lateral acceleration of the first turn to
    within 0.05 of the tyres' friction, with the sweep's largest sensor noise."""
    est = _estimates(controller, {"friction": friction, "sensor_noise": 1.0})
    assert est["straight"] is not None and abs(est["straight"] - friction) < 0.1, est
    assert abs(est["turned"] - friction) < 0.05, est


def test_a_heavier_car_leaves_the_turns_estimate_alone(controller):
    """Mass scales the tyres' peaks with the load, so the lateral acceleration's estimate holds on a
    car 20 % heavier (the straight's is biased by it: the drag does not scale with the mass)."""
    est = _estimates(controller, {"friction": 0.7, "mass_scale": 1.2})
    assert abs(est["turned"] - 0.7) < 0.05, est


def test_the_estimate_waits_for_its_excitation_and_stays_in_range(controller):
    params = controller.surrogate_params()
    grip = GripEstimate(params)
    assert grip.value is None
    R = np.array([0.0, 30.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    grip.add(R, 0.0, 0.0, (0.0, 0.0))  # no slip, no turn: no information
    assert grip.value is None and grip.steady
    for _ in range(400):  # a car that accelerates far harder than its tyres could: the range's top
        grip.add(R, 0.0, 0.02, (5.0, 0.0))
    assert grip.value == GRIP_RANGE[1]
    grip.add(R, 0.0, float("nan"), (0.0, 0.0))  # a non-finite period is left out
    assert grip.value == GRIP_RANGE[1]


def test_the_speed_law_slows_for_less_grip(u2):
    """``grip`` g: U2's speed for a turn 1/g as sharp (its lateral level times g); 1 is the speed law as tuned."""
    v_hat, k = np.array([30.0, 30.0]), np.array([0.0, 0.01])
    as_tuned = u2.speed_reference(v_hat, k)
    np.testing.assert_array_equal(as_tuned, u2_steady_speeds(k, v_hat))
    slippery = TSKController(u2.gains, u2.antecedents, u2.metadata)
    slippery.grip = 0.6
    slowed = slippery.speed_reference(v_hat, k)
    assert slowed[0] == 30.0  # a straight: the target
    assert slowed[1] < as_tuned[1] - 1.0
    np.testing.assert_allclose(slowed[1], u2_steady_speeds(k[1:] / 0.6, v_hat[1:])[0])


def test_after_a_switch_the_bank_drives_slower_on_a_slippery_car(u2, tmp_path):
    """40 ms of steering delay on 0.75 of the grip: the drive switches to the bank after a second (from 2
    periods here: the test's stand-in bank holds no longer delay on this grip), the grip estimated by then
    (event ``grip``) slows its speed law; without ``grip_speed`` the same drive keeps the tuned speeds, and
    where nothing switches the option changes nothing, step for step."""
    params = replace(u2.surrogate_params(), servo=identified_example())
    bank = _same_bank(tmp_path / "bank", u2)

    def drive(delay, grip_speed):
        (case,) = sweep.fixed_cases({"steer_delay": delay, "friction": 0.75}, specs=[tasks.road(ROAD)])
        env, applied, sensed = sweep._case_env(case, u2, None, None)
        config = AdaptConfig(bank=str(bank), dead_zone=None, grip_speed=grip_speed, switch_from=2)
        return adapt_drive(env, u2, params=params, config=config, applied=applied, sensed=sensed,
                           critic=TSKCritic(u2.antecedents, r_scale=scales(params.servo.n_states)))

    plain, slowed = drive(0.04, False), drive(0.04, True)
    (event,) = [e for e in slowed.events if e["kind"] == "grip"]
    assert event["time"] == pytest.approx(1.0, abs=0.05) and "tyre grip 0.7" in event["detail"]
    assert not [e for e in plain.events if e["kind"] == "grip"] and plain.grip is None
    assert slowed.grip.shape == (len(slowed.gains),) and np.isnan(slowed.grip[0])
    assert slowed.trace.status == "finished" and abs(slowed.grip[-1] - 0.75) < 0.05
    assert np.mean(slowed.trace.state[:, 1]) < np.mean(plain.trace.state[:, 1]) - 0.5
    same, other = drive(0.0, False), drive(0.0, True)  # no dead time: no switch, the drive as it was
    assert not [e for e in other.events if e["kind"] in ("switched", "grip")]
    np.testing.assert_array_equal(same.trace.state, other.trace.state)


def test_grip_speed_is_the_default_and_a_file_without_it_replays_without_it():
    """On since the twelfth session (without a bank it does nothing: no estimate is kept); a configuration
    written before the field existed meant none. Not a boolean: refused, naming it."""
    from dhp.app.config import from_dict

    assert AdaptConfig().grip_speed is True
    assert from_dict({}, AdaptConfig).grip_speed is False
    assert from_dict({"grip_speed": True}, AdaptConfig).grip_speed is True
    with pytest.raises(ValueError, match="grip_speed must be true or false, got 'yes'"):
        AdaptConfig(grip_speed="yes")


def test_without_a_bank_no_grip_is_estimated(controller):
    res = adapt_drive(tasks.load("s_curve_04", **controller.previews), controller)
    assert AdaptConfig().grip_speed and res.grip is None
    assert not [e for e in res.events if e["kind"] == "grip"]


def test_the_adapt_stage_records_the_grip_estimate(u2, tmp_path):
    """``dhpcar adapt --set bank=DIR`` on a controller whose surrogate has the steering servo (the default's,
    stored): the estimate after each step goes into the recording beside the gains' changes, inside the
    allowed range (NaN before it is given)."""
    import rerun.chunk as rc
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    ctrl = with_stored_servo(u2)
    run = tmp_path / "run"
    run.mkdir()
    ctrl.save(run / "controller.json")
    _same_bank(run / "bank", ctrl)
    result = CliRunner().invoke(cli.app, ["adapt", "--run", str(run), "--road", "examples/roads/hairpin.json",
                                          "--set", f"bank={run / 'bank'}"])
    assert result.exit_code == 0, result.output
    chunks = rc.RrdReader(str(run / "adapt.rrd")).stream().to_chunks()
    grip = [c for c in chunks if str(c.entity_path) == "/validation/hairpin/series/grip"]
    assert grip, sorted({str(c.entity_path) for c in chunks if "series" in str(c.entity_path)})
    values = np.concatenate([np.asarray(c.to_record_batch().column("Scalars:scalars").to_pylist(), dtype=float).ravel()
                             for c in grip])
    given = values[np.isfinite(values)]
    assert len(given) > 0.5 * len(values) and np.all((given >= GRIP_RANGE[0]) & (given <= GRIP_RANGE[1]))


def test_a_series_with_a_view_of_its_own_is_plotted_apart(u2):
    """A recorded road's series (``RoadResult.series``) share one plot, except one that names its own:
    the grip (0.3-1) beside the gains' changes (thousandths) would draw as a flat line."""
    from dataclasses import replace as replaced

    import rerun.blueprint as rrb
    from test_recording_views import expressions, views

    from dhp.app.record import blueprint
    from dhp.app.stages import GRIP_VIEW
    from dhp.evaluate.validate import validate

    (road,) = validate(u2, [tasks.road("s_curve_03")])
    t = road.mujoco.time
    road = replaced(road, series={"dKy": (t, 0 * t), "dKpsi": (t, 0 * t), "grip": (t, 0 * t + 0.7, GRIP_VIEW)})
    plots = {v.name: expressions(v) for v in views(blueprint([road], []).root_container)
             if isinstance(v, rrb.TimeSeriesView) and "series" in str(v.origin)}
    series = "+ validation/s_curve_03/series/"
    assert plots == {"dKy, dKpsi over time": [series + "dKy", series + "dKpsi"], GRIP_VIEW: [series + "grip"]}
