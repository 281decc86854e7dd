"""Validation in MuJoCo and on the surrogate, and the Rerun recording read back."""

import shutil
import subprocess

import numpy as np
import pytest
import rerun.chunk as rc
from conftest import recorded_series

import tasks
from dhp.app.record import record_run
from dhp.evaluate.validate import GAP_METRICS, validate
from dhp.learn.critic import TSKCritic


@pytest.fixture(scope="module")
def results(hand_tuned):
    return validate(hand_tuned, [tasks.TRAINING_CURVES[2], tasks.HELD_OUT_ROADS[0]])


def test_validation_reports_both_plants_and_their_gap(results):
    for r in results:
        m = r.metrics
        for plant in ("mujoco", "surrogate"):
            assert {"max_abs_ye", "rms_ye", "max_sustained_lat_acc", "mean_speed", "crashed", "cost"} <= set(m[plant])
        for k in GAP_METRICS:
            assert m["gap"][k] == pytest.approx(m["mujoco"][k] - m["surrogate"][k])
        assert m["mujoco"]["status"] == "finished"
        # Both roads ask less than 4.5 m/s^2 at their speed: U2's steady level is what they ask.
        asked = max(abs(k) for _, k in r.track.segments) * m["nominal_speed"] ** 2
        assert m["mujoco"]["u2_steady_lat_acc"] == pytest.approx(asked) == m["surrogate"]["u2_steady_lat_acc"]
        assert m["passed"] == (m["mujoco"]["max_abs_ye"] <= 1.0 and m["mujoco"]["max_sustained_lat_acc"] <= 4.5)
        # Both plants drove the same road: their trajectories end near the same place.
        assert np.linalg.norm(r.mujoco.pose[-1, :2] - r.surrogate.pose[-1, :2]) < 5.0
    assert results[1].metrics["held_out"] and not results[0].metrics["held_out"]


def test_recording_verifies_and_holds_what_was_logged(tmp_path, results, hand_tuned):
    critic = TSKCritic()
    critic.weights[:] = np.random.default_rng(0).normal(size=critic.weights.shape)
    curves = {"U2": (np.random.default_rng(1).normal(size=(100, 3)), np.zeros((4, 25)), ["a", "b", "c"], 0.02)}
    path = record_run(tmp_path / "run.rrd", results, hand_tuned, critic, curves, internals=True)
    assert path.exists() and not list(tmp_path.glob(".*tmp"))
    rerun_cli = shutil.which("rerun")
    assert rerun_cli, "the rerun CLI comes with rerun-sdk"
    check = subprocess.run([rerun_cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    chunks = rc.RrdReader(str(path)).stream().to_chunks()
    entities = {str(c.entity_path) for c in chunks}
    name = results[0].name
    for expected in (f"/world/{name}/road/centre", f"/world/{name}/mujoco/chassis/geom_0",
                     f"/world/{name}/mujoco/chassis/eye_frame",
                     f"/world/{name}/mujoco/wheel_fl/geom_1", f"/world/{name}/surrogate/car",
                     f"/validation/{name}/mujoco/y_e", f"/validation/{name}/surrogate/kappa",
                     f"/validation/{name}/mujoco/firing/rule_12", f"/validation/{name}/mujoco/critic/lambda_y_e",
                     f"/summary/{name}", "/training/U2/y_e/b", "/training/U2/Kpsi/rule_03"):
        assert expected in entities, expected
    t, y = recorded_series(chunks, f"/validation/{name}/mujoco/y_e")
    np.testing.assert_allclose(y, results[0].mujoco.state[:, 3])
    np.testing.assert_allclose(t, results[0].mujoco.time, atol=1e-6)
    _, lam = recorded_series(chunks, f"/validation/{name}/mujoco/critic/lambda_y_e")
    np.testing.assert_allclose(lam, critic(results[0].mujoco.state, results[0].mujoco.road)[:, 3])
    t_train, train = recorded_series(chunks, "/training/U2/y_e/b")  # on the same timeline, every 5th step
    np.testing.assert_allclose(train, curves["U2"][0][::5, 1])
    np.testing.assert_allclose(t_train, np.arange(0, 100, 5) * 0.02, atol=1e-6)


def test_the_rules_firing_and_the_critic_are_recorded_only_when_asked(tmp_path, results, hand_tuned):
    plain = record_run(tmp_path / "a" / "run.rrd", results, hand_tuned, TSKCritic())
    entities = {str(c.entity_path) for c in rc.RrdReader(str(plain)).stream().to_chunks()}
    assert not any("/firing/" in e or "/critic/" in e for e in entities)
    full = record_run(tmp_path / "b" / "run.rrd", results, hand_tuned, TSKCritic(), internals=True)
    assert full.stat().st_size > 1.3 * plain.stat().st_size


def test_the_car_is_drawn_with_the_mjcf_geoms():
    from dhp.app.record import car_geoms

    geoms = car_geoms()
    assert [kind for kind, *_ in geoms["chassis"]] == ["box", "box"]  # body and cabin
    np.testing.assert_allclose(geoms["chassis"][0][1], [2.0, 0.85, 0.2])  # mjcf/car.xml's body_lower
    for wheel in ("wheel_fl", "wheel_rr"):
        kinds = [kind for kind, *_ in geoms[wheel]]
        assert kinds == ["cylinder", "box"]  # the tyre, and the rim bar that shows it spin
        assert geoms[wheel][0][1][0] == pytest.approx(0.3)  # wheel radius


def test_validation_on_a_process_pool_gives_the_sequential_results():
    """workers > 1 drives the MuJoCo roads in processes of their own: the same traces and metrics."""
    from dhp.learn.fuzzy import TSKController

    ctrl = TSKController.load("tests/data/controller.json")
    from dhp.evaluate.validate import POOL_ROADS

    specs = tasks.roads("held_out") + [tasks.road("s_curve_10")]
    assert len(specs) >= POOL_ROADS  # the pool is used
    one, pooled = validate(ctrl, specs), validate(ctrl, specs, workers=2)
    assert [r.name for r in pooled] == [s.name for s in specs]
    for a, b in zip(one, pooled):
        assert a.metrics == b.metrics
        np.testing.assert_array_equal(a.mujoco.state, b.mujoco.state)


def test_validation_with_video_on_a_process_pool_gives_the_same_frames():
    """With a camera the workers are spawned (a forked child's offscreen context can hang): the
    same traces and the same frames, bit for bit, as one road after another (after this process
    has rendered itself, the case that hung forked workers)."""
    from dhp.evaluate.rollout import Camera
    from dhp.evaluate.validate import POOL_ROADS
    from dhp.learn.fuzzy import TSKController
    from tasks.curves import RoadSpec

    ctrl = TSKController.load("tests/data/controller.json")
    specs = [RoadSpec(f"short_{i}", tasks.Track.from_segments([(40.0, 0.0), (30.0, (-1) ** i / 150.0)]), 20.0)
             for i in range(POOL_ROADS)]
    camera = Camera(width=48, height=32, fps=5.0)
    one, pooled = validate(ctrl, specs, camera=camera), validate(ctrl, specs, camera=camera, workers=2)
    for a, b in zip(one, pooled):
        assert a.metrics == b.metrics and len(a.mujoco.frames) >= 15
        np.testing.assert_array_equal(a.mujoco.state, b.mujoco.state)
        np.testing.assert_array_equal(a.mujoco.frames, b.mujoco.frames)
        assert a.mujoco.frames.std() > 1.0  # a picture, not a blank


def test_a_servo_controllers_critic_is_recorded_on_the_servos_states_too(tmp_path, results, hand_tuned):
    """A controller tuned on a servo surrogate has a critic over R and the servo's states: the
    recording evaluates it on the MuJoCo drive with the states the servo model holds along the
    drive's commands (a critic given R of the wrong width is refused, not read in part)."""
    from dataclasses import replace

    from dhp.learn.critic import scales
    from dhp.learn.fuzzy import TSKController
    from dhp.surrogate.bicycle import BicycleParams
    from dhp.surrogate.servo import Servo

    servo = Servo(0.0243)
    ctrl = TSKController(hand_tuned.gains, hand_tuned.antecedents,
                         {"trained_on": {"params": replace(BicycleParams(), servo=servo).to_dict()}})
    critic = TSKCritic(r_scale=scales(servo.n_states))
    critic.weights[:] = np.random.default_rng(2).normal(size=critic.weights.shape)
    path = record_run(tmp_path / "run.rrd", results, ctrl, critic, internals=True)
    chunks = rc.RrdReader(str(path)).stream().to_chunks()
    drive = results[0].mujoco
    _, lam = recorded_series(chunks, f"/validation/{results[0].name}/mujoco/critic/lambda_y_e")
    R = np.column_stack([drive.state, servo.states(drive.action[:, 0], body=drive.state[:, :3])])
    np.testing.assert_allclose(lam, critic(R, drive.road)[:, 3])
    assert np.any(R[:, 8] != 0) and not np.allclose(lam, critic(np.column_stack([drive.state, 0 * R[:, 7:]]),
                                                              drive.road)[:, 3])
    with pytest.raises(ValueError, match="this critic takes R of 9 components"):
        critic(drive.state, drive.road)
