"""Online DHP in MuJoCo (dhp.evaluate.adapt, `dhpcar adapt`): it learns, its guards hold, and
the stage writes its files whole or not at all."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc

import tasks
from dhp.evaluate.adapt import AdaptConfig, adapt_drive, measured_dead_time, with_rates
from dhp.learn.fuzzy import TSKController
from dhp.learn.train import DHPConfig

CONTROLLER = "tests/data/controller.json"
# Learning from the first step: the tests of what learning does and of its guards drive the nominal car,
# which the default dead zone keeps frozen (test_the_dead_zone_...).
LEARNING = AdaptConfig(dead_zone=None)


@pytest.fixture(scope="module")
def controller():
    return TSKController.load(CONTROLLER)


def _env(ctrl, road="s_curve_04"):
    return tasks.load(road, **ctrl.previews)


def test_adapting_learns_while_driving_and_leaves_the_offline_controller_alone(controller):
    offline = controller.gains.copy()
    res = adapt_drive(_env(controller), controller, config=LEARNING)
    assert res.trace.status == "finished" and res.events == [] and res.learning_from == 0.0
    assert res.updates == len(res.gains) > 500  # one update per control step
    assert np.all(np.isfinite(res.gains))
    moved = np.max(np.abs(res.gains[-1] - offline))
    assert 1e-4 < moved < 0.5  # it learned, within the trust region's reach
    np.testing.assert_array_equal(controller.gains, offline)  # the offline controller is not modified
    np.testing.assert_array_equal(res.controller.gains, res.gains[-1])
    assert res.controller.metadata["adapted"]["updates"] == res.updates


def test_a_diverging_update_is_caught_rolled_back_and_reported(controller):
    # Every update "explodes" past a tiny max_gain_step: the first one is caught before any gain moves.
    exploding = AdaptConfig(dhp=DHPConfig(trust_gain_step=1e-12, max_gain_step=1e-12), dead_zone=None)
    res = adapt_drive(_env(controller), controller, config=exploding)
    assert [e["kind"] for e in res.events] == ["diverged"] and "exceeds max_gain_step" in res.events[0]["detail"]
    assert res.updates == 0
    for g in res.gains:
        np.testing.assert_array_equal(g, controller.gains)
    assert res.trace.status == "finished"  # it drove on, frozen


def test_a_rising_running_cost_rolls_back_to_the_offline_gains(controller):
    # A fast learner and a rollback at any cost above the offline controller's own expected cost.
    strict = with_rates(AdaptConfig(rollback_factor=1.0, rollback_floor=0.0, dead_zone=None), actor_lr=5e-3)
    res = adapt_drive(_env(controller, "s_curve_09"), controller, config=strict)
    kinds = [e["kind"] for e in res.events]
    assert kinds == ["rollback"], res.events
    when = int(round(res.events[0]["time"] / 0.02))
    np.testing.assert_array_equal(res.gains[-1], controller.gains)  # back to the offline gains ...
    assert all(np.array_equal(g, controller.gains) for g in res.gains[when:])  # ... and frozen after
    assert res.updates == when


def test_the_dead_zone_keeps_the_offline_controller_where_the_surrogate_predicts_the_car(controller):
    """The default dead zone: on the nominal car the surrogate predicts every step within the zone,
    so nothing is learned and the drive is the frozen controller's own, step for step; on a car 20 %
    heavier with 20 % less grip the surrogate misses, and learning starts after a window."""
    from dhp.evaluate import sweep
    from dhp.evaluate.validate import drive_mujoco

    res = adapt_drive(_env(controller), controller)
    assert res.learning_from is None and res.updates == 0 and res.events == []
    assert all(np.array_equal(g, controller.gains) for g in res.gains)
    frozen = drive_mujoco(controller, tasks.road("s_curve_04"), "U2", "magic_formula", controller.vehicle,
                          controller.previews)
    np.testing.assert_allclose(res.trace.state, frozen.state, rtol=0, atol=1e-9)
    (case,) = sweep.fixed_cases({"mass_scale": 1.2, "friction": 0.8}, specs=[tasks.road("s_curve_04")])
    env, applied, sensed = sweep._case_env(case, controller, None, None)
    heavy = adapt_drive(env, controller, applied=applied, sensed=sensed)
    assert heavy.learning_from is not None and heavy.learning_from >= AdaptConfig().window
    start = int(round(heavy.learning_from / 0.02))
    assert heavy.updates > 0 and all(np.array_equal(g, controller.gains) for g in heavy.gains[:start])
    assert not np.array_equal(heavy.gains[start], controller.gains)  # the first update, where the zone let it
    assert heavy.controller.metadata["adapted"]["learning_from"] == heavy.learning_from
    with pytest.raises(ValueError, match=r"dead_zone must be None or three positive errors .* got \(0.0, 1.0, 1.0\)"):
        AdaptConfig(dead_zone=(0.0, 1.0, 1.0))


def test_bad_adapt_settings_are_refused():
    with pytest.raises(ValueError, match=r"rollback_factor must be >= 1, got 0.5"):
        AdaptConfig(rollback_factor=0.5)
    with pytest.raises(ValueError, match=r"rollback_lateral_error must be in \(0, 1.5\] m"):
        AdaptConfig(rollback_lateral_error=2.0)


def test_adapt_stage_writes_both_drives_and_the_gains_over_time(tmp_path):
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    shutil.copy(CONTROLLER, tmp_path / "controller.json")
    result = CliRunner().invoke(cli.app, ["adapt", "--run", str(tmp_path), "--road", "examples/roads/hairpin.json",
                                          "--set", "dhp.actor_lr=1e-3"])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "adapt.json").read_text())
    row = doc["roads"]["hairpin"]
    assert set(row) >= {"frozen", "adapting", "updates", "events", "cost_ratio"}
    assert doc["config"]["dhp"]["actor_lr"] == 1e-3
    assert row["cost_ratio"] == pytest.approx(row["adapting"]["cost"] / row["frozen"]["cost"])
    chunks = rc.RrdReader(str(tmp_path / "adapt.rrd")).stream().to_chunks()
    entities = {str(c.entity_path) for c in chunks}
    assert {"/validation/hairpin/series/dKpsi", "/validation/hairpin/frozen/y_e",
            "/validation/hairpin/mujoco/y_e"} <= entities
    # The road's summary panel says when learning started and what happened (the stage's own events)
    summary = next(c for c in chunks if str(c.entity_path) == "/summary/hairpin").to_record_batch()
    (text,) = summary.column("TextDocument:text").to_pylist()[0]
    start = row["learning_from"]
    said = "within the dead zone: nothing learned" if start is None else f"the dead zone opened at {start:.2f} s"
    assert said in text
    for e in row["events"]:
        assert f"* {e['kind']} at {e['time']:.2f} s: {e['detail']}" in text
    bad = CliRunner().invoke(cli.app, ["adapt", "--run", str(tmp_path), "--set", "dhp.gama=1"])
    assert bad.exit_code == 2 and "unknown setting 'dhp.gama'" in bad.output


def test_ctrl_c_during_adapt_writes_nothing(tmp_path, interrupt_stage):
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    shutil.copy(CONTROLLER, tmp_path / "controller.json")
    interrupt_stage("adapt")
    result = CliRunner().invoke(cli.app, ["adapt", "--run", str(tmp_path), "--quick"])
    assert result.exit_code == 130, result.output
    assert "interrupted" in result.output and "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["controller.json"]


def test_learning_is_carried_from_drive_to_drive_but_not_from_a_rolled_back_one(controller):
    from dhp.evaluate.adapt import adapt_drives

    runs = adapt_drives(lambda: _env(controller), controller, 2, config=LEARNING)
    assert [r.events for r in runs] == [[], []]
    # Drive 2 starts where drive 1 ended (its first update moves the gains by at most the trust region).
    assert np.max(np.abs(runs[1].gains[0] - runs[0].gains[-1])) <= 0.02 + 1e-12
    assert np.max(np.abs(runs[1].gains[0] - controller.gains)) > 1e-4
    strict = with_rates(AdaptConfig(rollback_factor=1.0, rollback_floor=0.0, dead_zone=None), actor_lr=5e-3)
    rolled = adapt_drives(lambda: _env(controller, "s_curve_09"), controller, 2, config=strict)
    assert [e["kind"] for r in rolled for e in r.events] == ["rollback", "rollback"]
    np.testing.assert_array_equal(rolled[1].gains[0] - rolled[0].gains[0], 0)  # drive 2 started afresh
    with pytest.raises(ValueError, match=r"drives must be an integer in \[1, 100\], got 0"):
        adapt_drives(lambda: _env(controller), controller, 0)


def test_the_kept_controller_is_the_best_clean_drive_that_beat_the_frozen_one(controller):
    from dhp.evaluate.adapt import adapt_drives, keep_best
    from dhp.evaluate.metrics import road_metrics

    # two clean drives (the margin rolls this controller back on this road)
    clean = AdaptConfig(rollback_margin=None, dead_zone=None)
    runs = adapt_drives(lambda: _env(controller, "s_curve_05"), controller, 2, config=clean)
    assert [r.events for r in runs] == [[], []]
    costs = [road_metrics(r.trace, 0.02)["cost"] for r in runs]
    best, kept = keep_best(runs, costs, frozen_cost=1e9)
    assert best == int(np.argmin(costs)) and kept is runs[best].controller
    assert keep_best(runs, costs, frozen_cost=min(costs)) == (None, None)  # nothing beat the frozen drive
    runs[best].events.append({"time": 1.0, "kind": "rollback", "detail": "test"})
    other = 1 - best
    assert keep_best(runs, costs, frozen_cost=1e9)[0] == other  # a rolled-back drive is never kept


def test_adapting_with_a_servo_surrogate_measures_the_servos_states_in_mujoco(controller):
    """With a servo in the surrogate (and a dead time of two periods) the plant's R carries the
    servo's states as MuJoCo has them (the slewed target, the wheels' angle, the waiting commands)
    and the wider critic learns on them; the drive finishes and learns."""
    from dataclasses import replace

    from dhp.evaluate.adapt import MuJoCoPlant
    from dhp.learn.critic import TSKCritic, scales
    from dhp.surrogate.bicycle import Roads, Surrogate
    from dhp.surrogate.servo import Servo

    params = replace(controller.surrogate_params(), servo=Servo(0.0243, 2))
    env = _env(controller)
    sur = Surrogate(params, Roads([env.task.track]), v_hat=env.task.speed, **controller.previews)
    plant = MuJoCoPlant(env, sur)
    commands = []
    for _ in range(30):
        R, road = plant.observe(None, None)
        u = controller.policy(R, road)
        commands.append(u[0, 0])
        plant.step(plant.frenet(), u)
    R, _ = plant.observe(None, None)
    assert R.shape == (1, 11) and plant.frenet().shape == (1, 11)
    assert R[0, 7] == pytest.approx(env.physics.steer_target())
    assert R[0, 8] == pytest.approx(float(np.mean(env.physics.steering_angles())))
    np.testing.assert_allclose(R[0, 9:], commands[::-1][:2])  # the newest first
    critic = TSKCritic(controller.antecedents, r_scale=scales(4))
    res = adapt_drive(_env(controller), controller, params=params, critic=critic, config=LEARNING)
    assert res.trace.status == "finished" and res.updates > 500
    assert np.max(np.abs(res.critic.weights[:, :, 7:])) > 0  # it learned on the servo's states


def test_adapting_with_a_compliance_tracks_its_lag_from_measured_states(controller):
    """With a second-order servo and a compliance in the surrogate the plant's R holds the
    wheels' steering rate as MuJoCo has it, and ends with the compliance's lag: the filter of the
    measured sideslip, yaw rate over speed and the angle the servo's period applies from its
    measured states."""
    from dataclasses import replace

    from dhp.evaluate.adapt import MuJoCoPlant
    from dhp.surrogate.bicycle import Roads, Surrogate
    from dhp.surrogate.servo import Compliance, Servo

    servo = Servo(0.0243, compliance=Compliance((0.0,) * 3, (-0.1, 0.4, -0.12), 0.85), natural_frequency=80.0)
    params = replace(controller.surrogate_params(), servo=servo, drive_delay=0.002)  # the drive's last slip last
    env = _env(controller)
    sur = Surrogate(params, Roads([env.task.track]), v_hat=env.task.speed, **controller.previews)
    plant = MuJoCoPlant(env, sur)
    rows, lags, slip = [], [], 0.0
    for _ in range(40):
        R, road = plant.observe(None, None)
        assert R[0, -1] == slip  # the last slip command sent (none before the first)
        u = controller.policy(R[:, :7], road)
        # the servo's period from its measured states (MuJoCo's target and angle) under this command
        applied = Servo(0.0243, natural_frequency=80.0).step(R[:, 7:10], u[:, 0])[0][0]
        assert R[0, 9] == pytest.approx(float(np.mean(env.physics.steering_rates())))
        rows.append([R[0, 0], R[0, 2] / R[0, 1], applied])
        lags.append(R[0, -4:-1])
        plant.step(plant.frenet(), u)
        slip = u[0, 1]
    assert R.shape == (1, 14) and plant.frenet().shape == (1, 14) == (1, sur.width)
    rows, lags = np.array(rows), np.array(lags)
    np.testing.assert_allclose(lags[0], [rows[0, 0], rows[0, 1], 0.0], atol=1e-15)  # at rest, wheels straight
    np.testing.assert_allclose(lags[1:], 0.85 * lags[:-1] + 0.15 * rows[:-1], atol=1e-12)
    assert np.abs(lags[:, 2]).max() > 1e-4  # the car steered: the lag moved


def test_adapting_on_a_local_model_learned_online(controller):
    """derivatives="rls": the Jacobians come from the recursive least squares model of the measured
    increments (dhp.evaluate.rls), started from the surrogate's; the drive learns and the estimate
    moves away from the prior (MuJoCo is not the surrogate)."""
    from dhp.evaluate.adapt import MuJoCoPlant
    from dhp.evaluate.rls import RLSConfig
    from dhp.surrogate.bicycle import Roads, Surrogate

    res = adapt_drive(_env(controller), controller, config=AdaptConfig(derivatives="rls", dead_zone=None))
    assert res.trace.status == "finished" and res.updates > 500 and res.events == []
    env = _env(controller)
    sur = Surrogate(controller.surrogate_params(), Roads([env.task.track]), v_hat=env.task.speed,
                    **controller.previews)
    plant = MuJoCoPlant(env, sur, rls=RLSConfig())
    for _ in range(200):
        R, road = plant.observe(None, None)
        plant.step(plant.frenet(), controller.policy(R, road))
    earlier = plant.rls.theta.copy()
    for _ in range(200):
        R, road = plant.observe(None, None)
        plant.step(plant.frenet(), controller.policy(R, road))
    assert plant.rls.updates > 300 and plant.rls.failed is None
    assert np.max(np.abs(plant.rls.theta - earlier)) > 1e-6  # it keeps learning
    with pytest.raises(ValueError, match="derivatives must be one of"):
        AdaptConfig(derivatives="exact")


def test_a_lateral_error_past_the_offline_controllers_expected_one_rolls_back(controller):
    """rollback_margin: a fast learner is rolled back as soon as |y_e| leaves the offline
    controller's own expected |y_e| (its surrogate drive) by the margin, long before the 1 m line."""
    fast = with_rates(AdaptConfig(rollback_margin=None, action_trust=None, dead_zone=None), actor_lr=5e-3)
    loose = adapt_drive(_env(controller, "s_curve_09"), controller, config=fast)
    guarded = adapt_drive(_env(controller, "s_curve_09"), controller,
                          config=AdaptConfig(dhp=fast.dhp, rollback_margin=0.02, action_trust=None, dead_zone=None))
    assert [e["kind"] for e in guarded.events] == ["rollback"]
    assert not loose.events or loose.events[0]["time"] > guarded.events[0]["time"]
    when = int(round(guarded.events[0]["time"] / 0.02))
    ye = abs(guarded.trace.state[when, 3])
    assert f"|y_e| {ye:.3g} m (limit" in guarded.events[0]["detail"] and ye < 0.5
    assert np.max(np.abs(guarded.trace.state[:, 3])) < np.max(np.abs(loose.trace.state[:, 3]))


def test_the_action_trust_region_holds_the_adapted_action_near_the_offline_one(controller):
    """action_trust: after every update the adapted action at the state it acts on is within
    the trust of the offline action (2 % of each half-range), though a fast learner pushes."""
    from tasks.interface import ACTION_SPEC

    trust = 0.02
    config = AdaptConfig(dhp=with_rates(AdaptConfig(), actor_lr=5e-3).dhp, action_trust=trust, rollback_margin=None,
                         dead_zone=None)
    res = adapt_drive(_env(controller, "s_curve_09"), controller, config=config)
    half = (np.asarray(ACTION_SPEC.maximum) - np.asarray(ACTION_SPEC.minimum)) / 2
    width = len(controller.critic().r_scale)
    gaps = []
    for k, gains in enumerate(res.gains[:-1]):
        R = np.zeros((1, width))
        R[0, :7] = res.trace.state[k + 1]  # the rules read R's first seven components
        road = res.trace.road[k + 1][None]
        adapted = TSKController(gains, controller.antecedents).forward(R, road)[0][0]
        gaps.append(np.abs(adapted - controller.forward(R, road)[0][0]) / half)
    gaps = np.array(gaps)
    assert gaps.max() <= trust * (1 + 1e-9)
    assert gaps.max() > 0.9 * trust  # the learner pushed to the edge: the region acted
    with pytest.raises(ValueError, match=r"action_trust must be None or in \(0, 1\]"):
        AdaptConfig(action_trust=0.0)
    with pytest.raises(ValueError, match=r"rollback_margin must be None or in \(0, 1.5\] m"):
        AdaptConfig(rollback_margin=-0.1)


def with_stored_servo(controller: TSKController) -> TSKController:
    """``controller`` tuned, as its metadata says, on the stored compliant surrogate (the default's
    steering servo: what a bank measures the dead time with), with a critic of that surrogate's R."""
    from dhp.learn.critic import TSKCritic, scales
    from dhp.surrogate.bicycle import BicycleParams

    stored = json.loads((Path(__file__).parent / "data" / "identified_compliant_params.json").read_text())
    servo = BicycleParams.from_dict(stored["params"]).servo
    return TSKController(controller.gains.copy(), controller.antecedents,
                         {**controller.metadata,
                          "trained_on": {**controller.metadata["trained_on"], "params": stored["params"]},
                          "critic": TSKCritic(controller.antecedents, r_scale=scales(servo.n_states)).to_dict()})


def _bank(folder, controller):
    """A stand-in bank: the controller for every dead time, its heading gains 0.8x for 4 periods
    and 0.9x for 3 (so that which one drives can be told apart)."""
    for d in range(6):
        ctrl = TSKController(controller.gains.copy(), controller.antecedents, dict(controller.metadata))
        ctrl.gains[:, 2] *= {4: 0.8, 3: 0.9}.get(d, 1.0)
        (folder / f"dead_time_{d}").mkdir(parents=True)
        ctrl.save(folder / f"dead_time_{d}" / "controller.json")
    return str(folder)


def test_with_a_bank_the_drive_measures_the_steering_dead_time_and_switches_to_its_controller(controller, tmp_path):
    """80 ms of steering delay in the case's FIFO: after a second the wheels' measured angles give
    4 periods, and the bank's controller for 4 periods drives on, frozen (with ``bank_biases`` "offline",
    its feedback with the offline one's steering biases); without a delay nothing switches and the drive
    learns. A bank with a controller missing is refused."""
    from dataclasses import replace

    from dhp.evaluate import sweep
    from dhp.learn.critic import TSKCritic, scales
    from dhp.surrogate.servo import identified_example

    bank = _bank(tmp_path / "bank", controller)
    params = replace(controller.surrogate_params(), servo=identified_example())
    config = AdaptConfig(bank=bank, dead_zone=None)
    for delay, switched in ((0.08, True), (0.0, False)):
        (case,) = sweep.fixed_cases({"steer_delay": delay, "sensor_noise": 1.0}, specs=[tasks.road("s_curve_04")])
        env, applied, sensed = sweep._case_env(case, controller, None, None)
        critic = TSKCritic(controller.antecedents, r_scale=scales(params.servo.n_states))
        res = adapt_drive(env, controller, params=params, config=config, applied=applied, sensed=sensed,
                          critic=critic)
        events = [e for e in res.events if e["kind"] == "switched"]
        if switched:
            assert len(events) == 1 and events[0]["detail"].startswith("dead time 4 periods measured")
            assert measured_dead_time(events[0]) == 4  # as a sweep.json's reader finds it
            assert events[0]["time"] == pytest.approx(1.0, abs=0.05)
            np.testing.assert_array_equal(res.controller.gains[:, 2], 0.8 * controller.gains[:, 2])
            assert np.all(res.gains[-1] == res.gains[60])  # frozen after the switch
        else:
            assert not [e for e in res.events if e["kind"] == "frozen"]
            assert not events and res.updates > 0  # it learned (until a guard, with this noise, stops it)
    (case,) = sweep.fixed_cases({"steer_delay": 0.08, "sensor_noise": 1.0}, specs=[tasks.road("s_curve_04")])
    env, applied, sensed = sweep._case_env(case, controller, None, None)
    late = adapt_drive(env, controller, params=params, config=replace(config, switch_from=5), applied=applied,
                       sensed=sensed, critic=TSKCritic(controller.antecedents, r_scale=scales(params.servo.n_states)))
    (event,) = [e for e in late.events if e["kind"] in ("switched", "frozen")]  # 4 periods, below switch_from 5
    assert event["kind"] == "frozen" and "dead time 4 periods measured" in event["detail"]
    assert measured_dead_time(event) == 4
    assert measured_dead_time({"kind": "rollback", "detail": "dead time 4 periods measured"}) is None
    np.testing.assert_array_equal(late.controller.gains, controller.gains)  # the offline gains, learning stopped
    env, applied, sensed = sweep._case_env(case, controller, None, None)
    short = adapt_drive(env, controller, params=params, config=replace(config, bank_choice=(0, 1, 2, 3, 3, 5)),
                        applied=applied, sensed=sensed,
                        critic=TSKCritic(controller.antecedents, r_scale=scales(params.servo.n_states)))
    (event,) = [e for e in short.events if e["kind"] == "switched"]  # 4 periods measured, the 3-period one named
    assert "dead time 4 periods measured" in event["detail"] and event["detail"].endswith(
        f"{Path(bank) / 'dead_time_3' / 'controller.json'}, with the offline controller's steering biases")
    np.testing.assert_array_equal(short.controller.gains[:, 2], 0.9 * controller.gains[:, 2])
    env, applied, sensed = sweep._case_env(case, controller, None, None)
    own = adapt_drive(env, controller, params=params, config=replace(config, bank_biases="offline"), applied=applied,
                      sensed=sensed, critic=TSKCritic(controller.antecedents, r_scale=scales(params.servo.n_states)))
    (event,) = [e for e in own.events if e["kind"] == "switched"]  # 4's feedback, the offline controller's biases
    assert event["detail"].endswith("with the offline controller's steering biases")
    np.testing.assert_array_equal(own.controller.gains[:, 2], 0.8 * controller.gains[:, 2])
    np.testing.assert_array_equal(own.controller.gains[:, 0], controller.gains[:, 0])
    with pytest.raises(ValueError, match=r"bank_biases must be one of \('bank', 'offline'\), or 6 .*got 'mine'"):
        AdaptConfig(bank_biases="mine")
    with pytest.raises(ValueError, match=r"or 6 of them \(one per measured dead time 0-5\), got \('bank', 'offline'\)"):
        AdaptConfig(bank_biases=("bank", "offline"))
    assert AdaptConfig(bank_biases="offline").bank_biases == ("offline",) * 6  # one word for every dead time
    with pytest.raises(ValueError, match=r"switch_from must be an integer number of periods in \[1, 5\], got 0"):
        AdaptConfig(switch_from=0)
    for wrong in ((0, 1, 2, 3, 4), (0, 1, 2, 3, 4, 6), (0, 1, 2, -1, 4, 5)):
        with pytest.raises(ValueError, match=r"bank_choice must be 6 dead times in \[0, 5\] periods, one per "
                                             r"measured dead time 0-5, got " + re.escape(repr(wrong))):
            AdaptConfig(bank_choice=wrong)
    shutil.rmtree(tmp_path / "bank" / "dead_time_2")
    with pytest.raises(ValueError, match="a controller per dead time 0-5 is needed; missing .*dead_time_2"):
        AdaptConfig(bank=bank)


def test_a_bank_blend_mixes_the_switched_controller_with_the_offline_one(controller, tmp_path):
    """``bank_blend``: at a share w for a measured dead time the switched gains are w of the bank's
    controller (its biases as ``bank_biases`` says) and 1 - w of the offline one's; 1 is the bank's alone,
    0 the offline controller; one number sets every dead time; anything outside [0, 1] is refused."""
    from dhp.evaluate.adapt import bank_controller
    from dhp.learn.fuzzy import grafted

    bank = _bank(tmp_path / "bank", controller)  # its 4-period controller's heading gains 0.8x the offline's
    offline = TSKController(controller.gains.copy(), controller.antecedents, dict(controller.metadata))
    offline.gains[:, 0] += 0.01  # steering biases that differ from the bank's, so that the graft shows
    alone, words = bank_controller(AdaptConfig(bank=bank), 4, offline)
    assert np.array_equal(alone.gains, grafted(TSKController.load(Path(bank) / "dead_time_4" / "controller.json"),
                                               offline).gains) and "blended" not in words  # bank_biases: offline
    config = AdaptConfig(bank=bank, bank_blend=(1.0, 1.0, 1.0, 1.0, 0.25, 1.0))
    mixed, words = bank_controller(config, 4, offline)
    np.testing.assert_allclose(mixed.gains, 0.25 * alone.gains + 0.75 * offline.gains, rtol=0, atol=1e-12)
    assert words.endswith("blended 0.25 of it with 0.75 of the offline controller")
    assert np.array_equal(bank_controller(config, 5, offline)[0].gains,  # 5 periods: the bank's alone
                          TSKController.load(Path(bank) / "dead_time_5" / "controller.json").gains)
    none, _ = bank_controller(AdaptConfig(bank=bank, bank_blend=0.0), 4, offline)
    assert np.array_equal(none.gains, offline.gains)
    assert AdaptConfig(bank_blend=0.5).bank_blend == (0.5,) * 6
    for wrong in (1.5, -0.1, float("nan"), (0.5, 0.5), True):
        with pytest.raises(ValueError, match=r"bank_blend must be a share in \[0, 1\], or 6 of them"):
            AdaptConfig(bank_blend=wrong)


def test_a_library_model_that_predicts_the_car_better_takes_over(controller, tmp_path):
    """A car on tyres of 0.7 friction: when the dead zone opens, the library's model with tyres of
    0.7 predicts it better than the drive's own surrogate, and that model's controller drives on,
    frozen. With 80 ms of steering delay instead the low-grip model predicts worse: nothing
    switches and the drive learns. On the nominal car the zone never opens."""
    from dataclasses import replace

    from dhp.evaluate import sweep

    params = controller.surrogate_params()
    grip = {name: replace(getattr(params, name), D=0.7 * getattr(params, name).D)
            for name in ("front", "rear", "drive")}
    metadata = {k: v for k, v in controller.metadata.items() if k != "critic"}
    low_grip = TSKController(controller.gains * [1.0, 1.0, 0.8, 1.0, 1.0, 1.0], controller.antecedents,
                             {**metadata, "trained_on": {"params": replace(params, **grip).to_dict()}})
    low_grip.save(tmp_path / "low_grip.json")
    config = AdaptConfig(library=(str(tmp_path / "low_grip.json"),))

    def drive(**perturbation):
        (case,) = sweep.fixed_cases(perturbation, specs=[tasks.road("s_curve_04")])
        env, applied, sensed = sweep._case_env(case, controller, None, None)
        return adapt_drive(env, controller, config=config, applied=applied, sensed=sensed)

    res = drive(friction=0.7)
    (event,) = res.events
    assert event["kind"] == "switched" and "low_grip.json predicts the car" in event["detail"]
    assert event["time"] == pytest.approx(res.learning_from)
    start = int(round(res.learning_from / 0.02))
    assert all(np.array_equal(g, controller.gains) for g in res.gains[:start])
    np.testing.assert_array_equal(res.gains[start], low_grip.gains)  # the library's controller from the switch
    assert np.all(res.gains[-1] == res.gains[start]) and res.updates == 0  # frozen
    delayed = drive(steer_delay=0.08)
    assert delayed.learning_from is not None and not [e for e in delayed.events if e["kind"] == "switched"]
    assert delayed.updates > 0
    nominal = drive()
    assert nominal.learning_from is None and nominal.events == [] and nominal.updates == 0
    with pytest.raises(ValueError, match="a library is consulted when the dead zone opens"):
        AdaptConfig(library=config.library, dead_zone=None)
    with pytest.raises(ValueError, match="library: controller files needed .*missing .*nowhere.json"):
        AdaptConfig(library=(str(tmp_path / "nowhere.json"),))
    with pytest.raises(ValueError, match=r"library_ratio must be in \(0, 1\], got 0"):
        AdaptConfig(library_ratio=0)


def test_the_prediction_example_drives_the_controller_the_switch_took(controller, tmp_path):
    """examples.predict_the_switch on one switched case: the surrogate told the case's car drives the
    offline controller and the bank's controller ``bank_choice`` names for the measured dead time: at 5
    periods (a bank copy of the offline gains) the two predictions are the same drive; at 4 (the bank's
    heading gains 0.8x) they differ; the frozen drive is told the dead time measured; MuJoCo's figures
    are the sweep's, inf where it crashed."""
    from dhp.evaluate.adapt import MEASURED
    from dhp.evaluate.sweep import make_cases
    from examples.predict_the_switch import predict

    bank = _bank(tmp_path / "bank", controller)
    drawn = make_cases(2, seed=0)[1].__dict__
    rows = {}
    for dead in (4, 5):
        event = {"kind": "switched", "detail": MEASURED.format(dead) + " (0.3 mrad rms): the bank's"}
        doc = {"cases": [{"case": drawn, "metrics": {"crashed": True, "max_abs_ye": 1.6, "passed": False}}],
               "adapting": {"config": AdaptConfig(bank=bank).to_dict(),
                            "cases": [{"case": drawn, "metrics": {"crashed": False, "max_abs_ye": 0.3, "passed": True},
                                       "adapted": {"events": [event]}}]}}
        (rows[dead],) = predict(doc, "sweep.json", controller)
    assert rows[5].predicted_bank == rows[5].predicted_frozen
    assert rows[4].predicted_bank != rows[4].predicted_frozen
    assert rows[4].predicted_frozen != rows[5].predicted_frozen  # the surrogate is told the dead time measured
    assert (rows[4].frozen, rows[4].adapting, rows[4].dead_time) == (np.inf, 0.3, 4)


def test_the_default_switch_keeps_the_offline_biases_at_3_and_4_periods_measured(controller, tmp_path):
    """``bank_biases`` per measured dead time: by default the bank's controller for a measured 3 or 4
    periods drives with the offline controller's steering biases K0 beside its own feedback gains, at 5
    with its own; one word sets all six; a config file written before the field existed replays with the
    bank's own biases everywhere (as it drove then)."""
    from dhp.app.config import from_dict
    from dhp.evaluate.adapt import bank_controller

    folder = tmp_path / "bank"
    for d in range(6):
        ctrl = TSKController(controller.gains.copy(), controller.antecedents, dict(controller.metadata))
        ctrl.gains[:, 0] *= 0.5  # the bank's smaller biases
        ctrl.gains[:, 1] *= 1.0 + 0.1 * d  # each dead time's own feedback
        (folder / f"dead_time_{d}").mkdir(parents=True)
        ctrl.save(folder / f"dead_time_{d}" / "controller.json")
    config = AdaptConfig(bank=str(folder))
    for dead, tuned_through, own_biases in ((3, 2, True), (4, 4, True), (5, 5, False)):
        chosen, detail = bank_controller(config, dead, controller)
        np.testing.assert_array_equal(chosen.gains[:, 1], controller.gains[:, 1] * (1.0 + 0.1 * tuned_through))
        expected = controller.gains[:, 0] * (1.0 if own_biases else 0.5)
        np.testing.assert_array_equal(chosen.gains[:, 0], expected)
        assert ("offline controller's steering biases" in detail) == own_biases
    old = from_dict({k: v for k, v in config.to_dict().items() if k != "bank_biases"}, AdaptConfig)
    assert old.bank_biases == ("bank",) * 6
    chosen, _ = bank_controller(old, 4, controller)
    np.testing.assert_array_equal(chosen.gains[:, 0], 0.5 * controller.gains[:, 0])


def test_the_bank_choice_example_drives_each_switched_case_with_every_bank_controller(controller, tmp_path):
    """examples.bank_choices.drives: a sweep's switched cases driven in MuJoCo by each bank controller
    (here the stand-in bank, 0.8x heading gains at 4 periods), each drive the one ``run_cases`` gives
    that controller; the sweep's own choice named per dead time; the unswitched cases kept aside."""
    from dhp.evaluate import sweep
    from dhp.evaluate.adapt import MEASURED, load_bank
    from examples.bank_choices import candidates, drives

    run = tmp_path / "run"
    run.mkdir()
    controller.save(run / "controller.json")
    bank = _bank(tmp_path / "bank", controller)
    cases = [c.__dict__ for c in sweep.make_cases(3, seed=0)[1:]]
    placeholder = {"crashed": False, "max_abs_ye": 0.2, "passed": True}
    switched = {"kind": "switched", "detail": MEASURED.format(4) + " (0.3 mrad rms): the bank's"}
    doc = {"cases": [{"case": c, "metrics": placeholder} for c in cases],
           "adapting": {"config": AdaptConfig(bank=bank).to_dict(),
                        "cases": [{"case": cases[0], "metrics": placeholder, "adapted": {"events": [switched]}},
                                  {"case": cases[1], "metrics": placeholder, "adapted": {"events": []}}]}}
    ctrls = candidates(run, bank)
    assert sorted(ctrls) == sorted([f"b{d}" for d in range(1, 6)] + [f"b{d}+" for d in range(1, 6)])
    out = drives(doc, {name: ctrls[name] for name in ("b3", "b4")})
    assert out["own"] == {"3": "b2+", "4": "b4+", "5": "b5"}  # the default choice and biases
    (row,) = out["rows"]
    assert (row["index"], row["dead"]) == (cases[0]["index"], 4) and len(out["others"]) == 1
    again = sweep.run_cases([sweep.Case(**cases[0])], load_bank(bank)[4], workers=1)[0]["metrics"]
    assert row["b4"] == again and row["b3"] != row["b4"]


def test_the_bank_choice_example_drives_each_case_adapting_with_every_choice_at_its_dead_time(tmp_path):
    """examples.bank_choices ``--adapting``: ``choosing`` names one bank controller for one measured
    dead time and leaves the others; each switched case's adapting drive then takes that controller at
    its switch. The sweep's own choice gives the sweep's adapting drive to the bit; another choice
    another controller (the stand-in bank's heading gains 0.9x at 3 periods, 0.8x at 4). A --bank other
    than the sweep's own is refused, naming both (the drives switch to the sweep's)."""
    from dhp import io
    from dhp.evaluate import sweep
    from examples.bank_choices import candidates, choosing, drives, main

    ctrl = with_stored_servo(TSKController.load(CONTROLLER))  # a surrogate with the servo: the bank measures
    run = tmp_path / "run"
    run.mkdir()
    ctrl.save(run / "controller.json")
    bank = _bank(tmp_path / "bank", ctrl)
    config = AdaptConfig(bank=bank)
    chosen = choosing(config, 4, "b3+")
    assert chosen.bank_choice == (0, 1, 2, 2, 3, 5) and chosen.bank_biases[4] == "offline"
    assert chosen.bank_biases[:4] == config.bank_biases[:4] and chosen.bank_blend == config.bank_blend
    assert choosing(config, 4, "b4").bank_biases[4] == "bank"
    with pytest.raises(ValueError, match="b<dead time> or b<dead time>\\+, got 'frozen'"):
        choosing(config, 4, "frozen")

    (case,) = sweep.fixed_cases({"steer_delay": 0.08, "sensor_noise": 1.0}, specs=[tasks.road("s_curve_04")])
    own = sweep.run_cases([case], ctrl, adapt=config, workers=1)[0]
    assert [e["detail"][:28] for e in own["adapted"]["events"] if e["kind"] == "switched"] == [
        "dead time 4 periods measured"]
    doc = {"cases": [{"case": case.__dict__, "metrics": own["metrics"]}],
           "adapting": {"config": config.to_dict(),
                        "cases": [{"case": case.__dict__, "metrics": own["metrics"], "adapted": own["adapted"]}]}}
    controllers = candidates(run, bank)
    out = drives(doc, {name: controllers[name] for name in ("b3", "b4+")}, adapting_from=ctrl)
    (row,) = out["rows"]
    assert out["own"]["4"] == "b4+" and row["dead"] == 4
    assert row["b4+"] == own["metrics"]  # the sweep's own choice: its adapting drive
    assert row["b3"]["max_abs_ye"] != own["metrics"]["max_abs_ye"]  # the 3-period controller drove on
    io.write_json(tmp_path / "sweep.json", doc)
    other = _bank(tmp_path / "other", ctrl)
    refused = "with the sweep's own bank: .*sweep.json switched to .*bank, --bank names .*other"
    with pytest.raises(SystemExit, match=refused):
        main(["--run", str(run), "--bank", other, "--sweep", str(tmp_path / "sweep.json"), "--adapting"])
