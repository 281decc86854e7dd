"""The state observer (``dhp.evaluate.observer``) between the sweep's noisy sensors and the controller,
in MuJoCo."""

import json
from dataclasses import replace

import numpy as np
import pytest
import rerun.chunk as rc

import tasks
from dhp.evaluate.observer import Observer
from dhp.evaluate.sweep import make_cases, nominal_case, perturbed_car, run_cases, run_frozen
from dhp.learn.critic import TSKCritic, scales
from dhp.learn.fuzzy import TSKController
from tasks.interface import CONTROL_TIMESTEP, STEER_RATE
from tests.conftest import dhpcar_in_process

CONTROLLER = "tests/data/controller.json"
NOISY = replace(nominal_case("s_curve_04"), sensor_noise=1.0, seed=3)  # the sweep's largest sensor noise


@pytest.fixture(scope="module")
def ctrl():
    return TSKController.load(CONTROLLER)


def test_a_gain_of_one_is_the_sensors_reading(ctrl):
    raw, through = (run_frozen([NOISY], ctrl.to_dict(), record=True, observer=g)[0] for g in (None, 1.0))
    assert through["metrics"]["max_abs_ye"] == pytest.approx(raw["metrics"]["max_abs_ye"], rel=1e-9)
    np.testing.assert_allclose(through["trace"].action, raw["trace"].action, atol=1e-9)


def test_the_observer_estimates_the_state_closer_than_the_sensors_read_it(ctrl):
    """Driving the noisy car on the estimate, every period: the estimate's miss of MuJoCo's true
    lateral and heading error is well below the sensors' (their noise: 5 cm and 5 mrad)."""
    spec = tasks.road(NOISY.road)
    physics, applied, sensed = perturbed_car(NOISY, ctrl.vehicle, spec.track)
    env = tasks.make_environment(spec.track, spec.speed, physics=physics, **ctrl.previews)
    observer = Observer(ctrl.surrogate_params(), spec.track, spec.speed, ctrl.previews, 0.5)
    ts, raw_miss, estimate_miss = env.reset(), [], []
    while not ts.last():
        true = ts.observation["state"]
        measured = sensed(true)
        estimate = observer.estimate(measured, ts.observation["progress"][0], env.physics)
        raw_miss.append(measured - true)
        estimate_miss.append(estimate - true)
        u = ctrl.policy(estimate[None], ts.observation["road"][None])[0]
        observer.sent(u)
        ts = env.step(applied(u))
    assert len(raw_miss) * CONTROL_TIMESTEP > 10.0  # the whole road (14 s), not a crash's first seconds
    raw_rms, estimate_rms = (np.sqrt(np.mean(np.square(m[1:]), axis=0)) for m in (raw_miss, estimate_miss))
    assert np.all(np.isfinite(estimate_rms))
    for k, name in ((3, "y_e"), (4, "psi_e")):
        assert estimate_rms[k] < 0.7 * raw_rms[k], name


def test_the_observer_takes_the_noise_off_the_steering_command(ctrl):
    """Why it matters (docs/ROBUSTNESS.md): read raw, the sweep's largest noise drives the commanded
    steering past the servo's slew limit on about a fifth of the periods; through the observer on
    almost none, with the car tracking as well."""
    raw, observed = (run_frozen([NOISY], ctrl.to_dict(), record=True, observer=g)[0] for g in (None, 0.5))

    def over_slew(result):
        return float(np.mean(np.abs(np.diff(result["trace"].action[:, 0])) / CONTROL_TIMESTEP > STEER_RATE))

    assert over_slew(raw) > 0.1
    assert over_slew(observed) < 0.2 * over_slew(raw)
    assert observed["metrics"]["max_abs_ye"] < raw["metrics"]["max_abs_ye"] + 0.02


@pytest.mark.parametrize("gain", [0, -0.5, 1.5, True, "0.5", float("nan")])
def test_an_observer_gain_outside_0_1_is_refused(ctrl, gain):
    with pytest.raises(ValueError, match=r"observer gain must be a number in \(0, 1\]"):
        run_cases(make_cases(1), ctrl, observer=gain)


def test_a_sweep_through_an_observer_drives_every_mode_through_it_and_says_so(ctrl, tmp_path):
    from dhp.app.stages import sweep_stage

    cases = [c for c in make_cases(6, 5) if c.sensor_noise > 0.3][:2]
    assert len(cases) == 2
    with pytest.raises(ValueError, match="observer gain"):
        sweep_stage(ctrl, tmp_path, 2, observer=2.0)  # refused before any drive: nothing written
    assert not (tmp_path / "sweep.json").exists()
    results, summary = sweep_stage(ctrl, tmp_path, 6, seed=5, adapt=True, observer=0.5)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["observer"] == 0.5
    by_index = {r["case"]["index"]: r for r in doc["cases"]}
    observed, raw = run_cases(cases, ctrl, observer=0.5), run_cases(cases, ctrl)
    for c, o, r in zip(cases, observed, raw):
        assert by_index[c.index]["metrics"] == o["metrics"]  # the sweep's frozen drive is the observed one
        assert o["metrics"]["max_abs_ye"] != r["metrics"]["max_abs_ye"]
    adapted = {r["case"]["index"]: r for r in doc["adapting"]["cases"]}
    again = run_cases(cases, ctrl, adapt=True, observer=0.5)
    assert [adapted[c.index]["metrics"] for c in cases] == [a["metrics"] for a in again]
    # judged again over noise draws (as examples.noise_draws does with a sweep.json's "observer"): draw 0 is
    # the sweep's own drive both ways, to the bit, only through the same observer
    from dhp.evaluate.adapt import AdaptConfig
    from dhp.evaluate.sweep import judge_over_draws

    rows = ([by_index[c.index] for c in cases], [adapted[c.index] for c in cases])
    judged = judge_over_draws(*rows, ctrl, AdaptConfig(), 2, over=-10.0, observer=doc["observer"])
    assert [r["frozen"][0] for r in judged["cases"]] == [by_index[c.index]["metrics"]["max_abs_ye"] for c in cases]
    assert [r["adapting"][0] for r in judged["cases"]] == [adapted[c.index]["metrics"]["max_abs_ye"] for c in cases]


def test_the_sweep_command_refuses_a_bad_gain_in_one_line(tmp_path):
    done = dhpcar_in_process("sweep", "--run", "tests/data", "--cases", "2", "--observer", "1.5", "--out",
                             tmp_path / "out")
    assert done.returncode == 2
    errors = [line for line in done.stdout.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "observer gain must be a number in (0, 1]" in errors[0] and "1.5" in errors[0]
    assert not (tmp_path / "out").exists()  # refused before the folder is made


def test_a_measured_dead_time_goes_into_the_observers_model(ctrl, tmp_path, monkeypatch):
    """``with_dead_time``: the commands sent wait in the model's servo as they wait in the car, and on
    a car with 80 ms of steering delay the retimed model predicts each period better than the one
    without; an adapting drive whose bank measures the dead time retimes its observer so."""
    from dhp.evaluate import adapt as adapt_lib
    from dhp.evaluate import sweep
    from dhp.surrogate.servo import identified_example

    params = replace(ctrl.surrogate_params(), servo=identified_example())
    (case,) = sweep.fixed_cases({"steer_delay": 0.08, "sensor_noise": 0.2}, specs=[tasks.road("s_curve_04")])
    spec = tasks.road(case.road)
    physics, applied, sensed = perturbed_car(case, ctrl.vehicle, spec.track)
    env = tasks.make_environment(spec.track, spec.speed, physics=physics, **ctrl.previews)
    own = Observer(params, spec.track, spec.speed, ctrl.previews, 0.5)
    ts, sent = env.reset(), []
    for _ in range(100):  # 2 s: the road's first straight, then its first turn begins
        R = own.estimate(sensed(ts.observation["state"]), ts.observation["progress"][0], env.physics)
        u = ctrl.policy(R[None], ts.observation["road"][None])[0]
        own.sent(u)
        sent.append(u[0])
        ts = env.step(applied(u))
    retimed = own.with_dead_time(4)
    assert retimed.sur.params.servo.dead_time == 4 and own.sur.params.servo.dead_time == 0
    np.testing.assert_array_equal(retimed.reading.waiting, sent[::-1][:4])  # the last four, newest first
    misses = {"own": [], "retimed": []}
    for _ in range(250):  # both fed the same measurements and commands through the turns
        measured = sensed(ts.observation["state"])
        for name, o in (("own", own), ("retimed", retimed)):
            R = o.estimate(measured, ts.observation["progress"][0], env.physics)
            misses[name].append(o.innovation[[2, 4]])  # yaw rate, heading error
        u = ctrl.policy(R[None], ts.observation["road"][None])[0]
        own.sent(u)
        retimed.sent(u)
        ts = env.step(applied(u))
    own_rms, retimed_rms = (np.sqrt(np.mean(np.square(misses[k]), axis=0)) for k in ("own", "retimed"))
    assert np.all(retimed_rms < own_rms)
    with pytest.raises(ValueError, match=r"dead_time must be an integer number of periods in \[0, 5\], got 6"):
        own.with_dead_time(6)

    retimings = []
    real = Observer.with_dead_time
    monkeypatch.setattr(Observer, "with_dead_time", lambda self, d: retimings.append(d) or real(self, d))
    bank = tmp_path / "bank"
    for d in range(6):
        (bank / f"dead_time_{d}").mkdir(parents=True)
        ctrl.save(bank / f"dead_time_{d}" / "controller.json")
    env, applied, sensed = sweep._case_env(case, ctrl, None, None)
    critic = TSKCritic(ctrl.antecedents, r_scale=scales(params.servo.n_states))  # the servo's states too
    res = adapt_lib.adapt_drive(env, ctrl, params=params, config=adapt_lib.AdaptConfig(bank=str(bank), dead_zone=None),
                                applied=applied, sensed=sensed, observer=0.5, critic=critic)
    (event,) = [e for e in res.events if e["kind"] == "switched"]
    assert adapt_lib.measured_dead_time(event) == 4 and retimings == [4]


def test_the_sweep_command_drives_through_the_observer_it_is_given(tmp_path):
    done = dhpcar_in_process("sweep", "--run", "tests/data", "--cases", "2", "--seed", "5", "--observer", "0.5",
                             "--out", tmp_path)
    assert done.returncode == 0, done.stdout
    assert "every drive through a state observer of gain 0.5" in done.stdout
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["observer"] == 0.5
    again = run_cases(make_cases(2, 5), TSKController.load(CONTROLLER), observer=0.5)
    assert [r["metrics"] for r in doc["cases"]] == [r["metrics"] for r in again]
    # the recording's worst-case tabs say so in their summary panels, read back from sweep.rrd
    chunks = rc.RrdReader(str(tmp_path / "sweep.rrd")).stream().to_chunks()
    panels = [c for c in chunks if str(c.entity_path).startswith("/summary/case_")]
    assert panels
    for panel in panels:
        (text,) = panel.to_record_batch().column("TextDocument:text").to_pylist()[0]
        assert "every drive through a state observer of gain 0.5" in text
